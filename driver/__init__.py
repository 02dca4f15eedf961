"""manylights: a many-light renderer with OpenCL kernels, driven from Python.

    import manylights
    scene = manylights.load("scenes/cornell-36.xml")
    result = manylights.render(scene, "tree", spp=16)
    result.write("cornell-36.exr")

The face is imported on first use, so that `import manylights` stays cheap: load, render
and Result from manylights.api, compare and variance from manylights.api_analysis.
Everything else stays importable where it is."""

from manylights.errors import ManylightsError, SceneError  # noqa: F401
from manylights.version import __version__  # noqa: F401

# The face: each name and the module that defines it (imported by name below, so that the
# package's import graph shows the edges: tests/cli/test_layers.py).
FACE = {"load": "api", "render": "api", "Result": "api",
        "compare": "api_analysis", "variance": "api_analysis"}


def __getattr__(name: str):
    if FACE.get(name) == "api":
        from manylights import api as module
    elif FACE.get(name) == "api_analysis":
        from manylights import api_analysis as module
    else:
        raise AttributeError(f"module 'manylights' has no attribute {name!r}")
    value = getattr(module, name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(FACE))
