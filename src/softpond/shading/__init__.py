"""What the per-pixel shaders share: their uniforms and the choice of path.

- ``shading.uniforms``: one record per shader (light, water, terrain, column, textured, sky),
  built once per frame from the scene, read by the NumPy reference shaders
  (``scene.materials``, ``water``), the compiled kernels (``compiled``), the port kit and the
  physical reference;
- ``shading.path``: the one place that picks, per mesh, the compiled kernel or the NumPy shader.
"""
