"""``python -m softpond``: the ``softpond`` command line (``softpond.cli``), for a source tree
that is on ``sys.path`` but not installed (``PYTHONPATH=src python -m softpond golden check``)."""

import sys

from softpond.cli import main

if __name__ == "__main__":
    sys.exit(main())
