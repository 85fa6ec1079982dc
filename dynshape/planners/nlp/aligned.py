"""Exactly aligned postures and the best chain of them: the NLP's global start (issue 11, in progress).

:func:`resolve_alignment` decides the alignment form of a plan before the program is built.
"""

from __future__ import annotations

from dynshape.task.problem import Problem

__all__ = ["resolve_alignment"]


def resolve_alignment(problem: Problem, options: dict) -> tuple[dict, str]:
    """The NLP options with the alignment form decided, and a note for the plan's status.

    For now the options are returned as they are (the registry's default applies).
    """
    return dict(options), ""
