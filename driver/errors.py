"""Errors a user can cause. The CLI prints each as one line and exits with status 2."""


class ManylightsError(Exception):
    """A problem with the user's input or environment (not a bug in manylights)."""


class SceneError(ManylightsError):
    """A problem in a scene file, located by file and line where known."""

    def __init__(self, message, path=None, line=None):
        self.message = message
        self.path = path
        self.line = line
        where = ""
        if path is not None:
            where = f"{path}:{line}: " if line is not None else f"{path}: "
        super().__init__(where + message)
