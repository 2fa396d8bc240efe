"""setuptools hooks for the one build option pyproject.toml cannot state: shipped kernels.

``SOFTPOND_SHIP_KERNELS=1 pip wheel . --no-build-isolation`` (``scripts/build_wheel.py`` runs it)
builds a release wheel: after the sources are copied into the build folder, every kernel is
compiled there for the baseline CPU (``softpond.tools.shipkernels``, into ``softpond/_kernels``),
and the wheel is a platform wheel (``cp311-cp311-linux_x86_64``), since its kernels are for one
Python, platform and numba. Without the variable the wheel is pure Python and its kernels
compile on the first run (docs/performance.md, "The first run and the kernel cache").
"""

import os
import subprocess
import sys

from setuptools import Distribution, setup
from setuptools.command.build_py import build_py

SHIP = os.environ.get("SOFTPOND_SHIP_KERNELS", "").strip() == "1"


class BuildWithKernels(build_py):
    def run(self):
        super().run()
        if SHIP:
            out = os.path.join(self.build_lib, "softpond", "_kernels")
            subprocess.run([sys.executable, "-m", "softpond.tools.shipkernels", out, "--source", self.build_lib],
                           check=True, env={**os.environ, "PYTHONPATH": os.path.abspath(self.build_lib)})


class PlatformDistribution(Distribution):
    def has_ext_modules(self):  # compiled kernels inside: a platform wheel
        return SHIP


setup(cmdclass={"build_py": BuildWithKernels}, distclass=PlatformDistribution)
