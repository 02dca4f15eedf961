"""The package's version, in a module of its own: any module can name it without importing
the package itself, whose face (manylights.load, render, ...) sits above everything."""

__version__ = "0.1.0"
