"""The per-pixel shaders (paper §2.1-§4): each NumPy reference shader beside its compiled kernel,
the records both read, and the one place that picks between them.

- ``shading.water`` (the water shader, steps 1-8, and the step-8 and murk blends the kernel
  and the physical reference call) and ``shading.water_kernel`` (the same shader as one numba
  loop over the water's pixels);
- ``shading.materials`` (terrain, column, textured, sky) and ``shading.materials_kernel``;
- ``shading.kernel_common``: what the kernels share (the ``Tex`` and ``Frags`` records, the
  texture lookup, NumPy's float32 rules one value at a time);
- ``shading.uniforms``: one record per shader (light, water, terrain, column, textured, sky),
  built once per frame from the scene, read by the reference shaders and the kernels alike, and
  written into the port kit;
- ``shading.path``: the one place that picks, per mesh, the kernel or the reference shader, and
  runs the reference where a kernel meets a lookup coordinate that is not finite.

``RenderSettings.shading = "compiled"`` (the default) runs the kernels (issue 15;
docs/performance.md); ``"numpy"`` runs the reference shaders, which the walkthrough teaches from
and tests/test_compiled.py holds the kernels to bit for bit.
"""
