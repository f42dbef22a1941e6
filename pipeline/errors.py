"""Every exception the package raises on purpose, in one place.

Input errors (``ValueError`` subclasses, exit status 2 on the command line, the message
naming the field or key and the value):

- :class:`DesignError`: a design parameter out of its range (``n_packets=5`` not dividing
  ``n_blades=48``);
- :class:`StudyError`: a study file (file, dotted TOML key, value, what is allowed);
- :class:`SearchError`: a search file or search option, a :class:`StudyError`;
- :class:`ExpressionError`: an objective or constraint expression that is not allowed;
- :class:`UsageError`: bad command-line input outside the above (files, formats).

Environment errors:

- :class:`StorageError`: a results directory that cannot be used (exit status 2, the
  message says what to do);
- :class:`RunError`: a run that could not finish (scheduler unreachable, a chunk failing
  repeatedly; exit status 1).

Warnings:

- :class:`IncompleteResultsWarning`: figures drawn from results that hold fewer designs
  than their study, or a search none of whose trials completed (the command line prints
  it as ``warning: ...``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["NO_VALUE", "DesignError", "ExpressionError", "IncompleteResultsWarning",
           "RunError", "SearchError", "StorageError", "StudyError", "UsageError"]


class _NoValue:
    """Marks a StudyError that has no single offending value (pickles by name)."""

    def __repr__(self) -> str:
        return "<none>"

    def __reduce__(self) -> str:
        return "_NO_VALUE"


_NO_VALUE: Any = _NoValue()
NO_VALUE: Any = _NO_VALUE
"""The ``value`` of an error about no single value (a missing key, a syntax error)."""


def show(value: object, limit: int = 80) -> str:
    """``repr(value)``, shortened to ``limit`` characters for messages."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class DesignError(ValueError):
    """Bad design input: names the field, the offending value and what is allowed
    (``value`` :data:`NO_VALUE`: the field is missing, and ``allowed`` says why it is
    needed)."""

    def __init__(self, field: str, value: object, allowed: str, row: int | None = None):
        self.field = field
        self.value = value
        self.allowed = allowed
        self.row = row
        where = "" if row is None else f" (design row {row})"
        if value is NO_VALUE:  # a field that is not there at all
            super().__init__(f"missing {field}{where}: {allowed}")
        else:
            # a NumPy scalar as the number it is (48.5, not np.float64(48.5))
            shown = value.item() if hasattr(value, "item") and hasattr(value, "dtype") \
                and getattr(value, "ndim", 1) == 0 else value
            super().__init__(f"invalid {field}={show(shown)}{where}: must be {allowed}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.field, self.value, self.allowed, self.row))


class StudyError(ValueError):
    """A study file that cannot be used: names the file, the key and the value.

    Attributes
    ----------
    path : the study file (or ``"<string>"``)
    key : dotted TOML key, e.g. ``parameters.speed.linspace``
    value : the offending value (:data:`NO_VALUE` when not applicable)
    problem : what is wrong / what is allowed
    """

    def __init__(self, path: str, key: str, value: object, problem: str):
        self.path = path
        self.key = key
        self.value = value
        self.problem = problem
        shown = "" if value is _NO_VALUE else f" = {show(value)}"
        super().__init__(f"{path}: {key}{shown}: {problem}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.path, self.key, self.value, self.problem))


class SearchError(StudyError):
    """A search file (or search option) that cannot be used.

    A :class:`StudyError`: the message names the file, the dotted key
    (``search.space.shroud_stiffness.low``), the offending value and what is allowed.
    """


class ExpressionError(ValueError):
    """An expression that is not allowed or refers to an unknown name.

    Attributes
    ----------
    text : the expression
    problem : what is wrong (names the offending construct and its column)
    """

    def __init__(self, text: str, problem: str):
        self.text = text
        self.problem = problem
        super().__init__(f"{problem} in expression {text!r}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.text, self.problem))


class UsageError(Exception):
    """Bad command-line input detected outside parameter validation (files, formats)."""


class StorageError(Exception):
    """A results directory that cannot be used or written; the message says what to do."""


class RunError(RuntimeError):
    """A run that could not finish (scheduler unreachable, a chunk failing repeatedly)."""


class IncompleteResultsWarning(UserWarning):
    """Results that hold fewer designs than their study (a run not finished, a chunk file
    deleted), or a search none of whose stored trials completed: what is drawn from them
    leaves the rest out."""
