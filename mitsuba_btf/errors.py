"""The one exception type for bad user input."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from a user: a file or value that cannot be used.

    The message is one line that names the file (when there is one) and the
    problem; the CLI prints it and exits with status 2.
    """

    def __init__(self, path, problem: str):
        self.path = None if path is None else str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)
