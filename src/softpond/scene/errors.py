"""What the scene package raises and warns: defined below every module that raises it, so that
each imports it from here and none imports the package it is part of (``tests/test_imports.py``)."""


class SceneError(ValueError):
    """A scene cannot be built from its inputs (config file, image, value); one-line message."""


class SceneWarning(UserWarning):
    """A scene that renders but likely not as meant (a closed mesh facing inward); the command
    line prints it as one line, ``softpond: warning: ...``."""
