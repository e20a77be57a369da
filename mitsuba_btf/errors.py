"""The one exception type for bad user input."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from a user: a file or value that cannot be used.

    The message is one line that names the file (when there is one) or the
    function's parameter (``param``) and the problem; the CLI prints it,
    naming the parameter's command-line flag instead, and exits with status 2.
    """

    def __init__(self, path, problem: str, param: str | None = None):
        self.path = None if path is None else str(path)
        self.problem = problem
        self.param = param
        where = self.path or param
        super().__init__(f"{where}: {problem}" if where else problem)

    def __reduce__(self):
        # Raised in a worker process, it crosses back to the caller pickled: keep its parts.
        return (type(self), (self.path, self.problem, self.param))


def describe_differences(before: dict, now: dict, ignore=()) -> str:
    """``"key: A there, B now; ..."`` for the keys whose values differ ("" when none do).

    The refusals to resume an output made with other options use it, so that
    the user sees which option to change back and to what.
    """
    keys = sorted((set(before) | set(now)) - set(ignore))
    return "; ".join(f"{k}: {before.get(k)!r} there, {now.get(k)!r} now" for k in keys
                     if before.get(k) != now.get(k))
