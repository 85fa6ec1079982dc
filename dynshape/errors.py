"""User-facing errors.

Every problem with the user's input (a file, a key, a path point, a joint) is raised as
:class:`DynshapeError` with a one-line message that names what is wrong. The CLI prints that line
and exits non-zero; anything else reaching the CLI is a bug and keeps its traceback.
"""

from __future__ import annotations


class DynshapeError(ValueError):
    """Bad input or an impossible request, with a one-line message naming the culprit."""


class ModelError(DynshapeError):
    """The robot description cannot be used (missing file, unsupported joint, bad frame)."""


class ProblemError(DynshapeError):
    """A problem file is malformed (unknown key, wrong type, missing section or file)."""


class InfeasibleError(DynshapeError):
    """The task cannot be done at all (e.g. a path point out of reach), detected before solving."""
