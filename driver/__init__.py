"""manylights: a many-light renderer with OpenCL kernels, driven from Python.

    import manylights
    scene = manylights.load("scenes/cornell-36.xml")
    result = manylights.render(scene, "tree", spp=16)
    result.write("cornell-36.exr")

The face (load, render, Result) is manylights.api, imported on first use
so that `import manylights` stays cheap; everything else stays importable where it is."""

from manylights.errors import ManylightsError, SceneError  # noqa: F401
from manylights.version import __version__  # noqa: F401

FACE = ("load", "render", "Result")


def __getattr__(name: str):
    if name in FACE:
        from manylights import api
        value = getattr(api, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'manylights' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(FACE))
