import os

# Silence colour-science's import warnings in tests, as the package does for users.
os.environ.setdefault("COLOUR_SCIENCE__FILTER_USAGE_WARNINGS", "True")

# pyopencl's fixtures: `ctx_factory` is parametrised over the OpenCL devices present
# (PYOPENCL_TEST=portable selects PoCL).
from pyopencl.tools import pytest_generate_tests_for_pyopencl as pytest_generate_tests  # noqa: E402,F401
