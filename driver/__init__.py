"""manylights: a many-light renderer with OpenCL kernels, driven from Python."""

__version__ = "0.1.0"

from manylights.errors import ManylightsError, SceneError  # noqa: E402,F401
