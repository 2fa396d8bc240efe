"""Shading: the per-pixel shaders' uniforms (``uniforms``), one record per shader and frame."""
