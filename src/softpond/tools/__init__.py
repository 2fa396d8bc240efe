"""Tools built on softpond's core, for the people who test against it.

The core (``softpond.render`` and the pipeline under it: scene, passes, raster, texture, water)
knows nothing of these; each tool is a client of the core's modules, and the command line
(``softpond.cli``) registers the ones that are subcommands:

- ``golden``: the golden images, bit for bit (``softpond golden check|update``);
- ``export``: the port kit, everything a GPU port needs to render the same frame
  (``softpond export``);
- ``compare``: a port's stages against the kit's, by tolerance profile (``softpond compare``);
- ``bench`` and ``glbench``: run time against error, and against Mesa llvmpipe through the GL
  port (``softpond bench``);
- ``stress``: hostile cases and the invariants every frame keeps, with the float64 oracle of the
  precision study (``scripts/stress.py``);
- ``docpage``: generated sections of the docs pages.

The tools import the core inside the functions that run it, on purpose: the command line
builds every subcommand's parser at start (``softpond --help``, a mistyped option), and that
must not import numba and the pipeline, which take a second; each command imports what it runs.
Optional packages (moderngl, flip-evaluator, matplotlib) are imported where they are used, so a
tool without them still runs what does not need them.
"""
