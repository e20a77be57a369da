"""The one exception type for bad user input."""

from __future__ import annotations

import re


class InputError(ValueError):
    """Bad input from a user: a file or value that cannot be used.

    The message is one line that names the file (when there is one) or the
    function's parameter (``param``) and the problem; the CLI prints it,
    naming the parameter's command-line flag instead, and exits with status 2.

    ``fixes`` maps the parameters a remedy in the message names to their
    value (``True`` for a switch, else a placeholder such as ``"FILE"``); the
    problem refers to them as ``{name}``.  The library's message shows them as
    arguments (``resume=True``), the CLI's as flags (``--resume``), so neither
    names the other's spelling.
    """

    def __init__(self, path, problem: str, param: str | None = None, fixes: dict | None = None):
        self.path = None if path is None else str(path)
        self.problem = problem
        self.param = param
        self.fixes = dict(fixes or {})
        super().__init__(self.message())

    def message(self, spell=None, with_where: bool = True) -> str:
        """The one-line message, each fix spelled by ``spell(name, value)`` (default: as an argument)."""
        spell = spell or (lambda name, value: f"{name}={value}")
        # Only ``{name}`` of a fix is replaced: other braces (a quoted file's JSON) stay as they are.
        problem = re.sub(r"\{(\w+)\}", lambda m: spell(m[1], self.fixes[m[1]]) if m[1] in self.fixes else m[0],
                         self.problem)
        where = self.path or self.param
        return f"{where}: {problem}" if where and with_where else problem

    def __reduce__(self):
        # Raised in a worker process, it crosses back to the caller pickled: keep its parts.
        return (type(self), (self.path, self.problem, self.param, self.fixes))


def describe_differences(before: dict, now: dict, ignore=()) -> str:
    """``"key: A there, B now; ..."`` for the keys whose values differ ("" when none do).

    The refusals to resume an output made with other options use it, so that
    the user sees which option to change back and to what.
    """
    keys = sorted((set(before) | set(now)) - set(ignore))
    return "; ".join(f"{k}: {before.get(k)!r} there, {now.get(k)!r} now" for k in keys
                     if before.get(k) != now.get(k))
