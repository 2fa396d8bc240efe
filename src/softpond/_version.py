"""softpond's version, defined once: the package, the kits, the golden records and the
wheel's metadata (pyproject.toml reads it) all take it from here."""

__version__ = "0.1.0"
