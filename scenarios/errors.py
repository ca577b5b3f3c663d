"""Exceptions raised while reading and validating scenarios.

Hierarchy::

    ValueError
    └── ScenarioError          a scenario file or dict is unreadable or invalid
        └── ScenarioNotFound   a name is neither a built-in scenario nor an existing file

Every message is one line that names where the problem is and what came, e.g.::

    case.toml: robots.speed: must be > 0 (got -0.1)
    case.toml: line 3, column 9: invalid TOML: Invalid value
    unknown scenario 'cas2' (did you mean 'case2'?); built-ins: case1, case2, case3, case4,
    large, smoke; or give a path to a .toml file
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["MISSING", "Issue", "ScenarioError", "ScenarioNotFound"]


class _Missing:
    """Sentinel type for "no value was given" (distinct from ``None``, a legitimate value)."""

    _instance: _Missing | None = None

    def __new__(cls) -> _Missing:
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "MISSING"

    def __reduce__(self) -> str:
        return "MISSING"


MISSING: Any = _Missing()
"""Marks an :class:`Issue` or :class:`ScenarioError` without a bad value (e.g. a missing key)."""


@dataclass(frozen=True)
class Issue:
    """One validation problem: where (dotted field path), what is wrong, and what came.

    Attributes:
        path: dotted field path such as ``robots.speed`` or ``field.peaks[1].sigma``; empty for
            the document as a whole.
        reason: what was expected, e.g. ``must be > 0``.
        value: the offending value, or :data:`MISSING` when there is none (a missing key).
    """

    path: str
    reason: str
    value: Any = MISSING

    def describe(self) -> str:
        """The issue as ``path: reason (got value)``."""
        head = f"{self.path}: {self.reason}" if self.path else self.reason
        if self.value is MISSING:
            return head
        return f"{head} (got {_short_repr(self.value)})"


def _short_repr(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class ScenarioError(ValueError):
    """Raised when a scenario cannot be read or fails validation.

    Raised by :func:`scenarios.load_scenario`, :func:`scenarios.scenario_from_dict` and
    :meth:`scenarios.Scenario.with_overrides` for unreadable files, TOML syntax errors, unknown
    keys, wrong types and values out of bounds. When several fields are wrong, the first one is
    reported in the message and all of them are in :attr:`issues`.

    Attributes:
        source: the file (as given by the user), ``<dict>``, or another label; may be ``None``.
        path: dotted field path of the first issue (``robots.speed``), or ``None``.
        reason: what is wrong with it.
        value: the bad value, or :data:`MISSING`.
        line: 1-based line of a TOML syntax error, else ``None``.
        column: 1-based column of a TOML syntax error, else ``None``.
        issues: every issue found (the first one is the one in the message).
    """

    def __init__(
        self,
        reason: str,
        *,
        source: str | None = None,
        path: str | None = None,
        value: Any = MISSING,
        line: int | None = None,
        column: int | None = None,
        issues: tuple[Issue, ...] = (),
    ) -> None:
        self.reason = reason
        self.source = source
        self.path = path
        self.value = value
        self.line = line
        self.column = column
        self.issues = issues or ((Issue(path or "", reason, value),) if path is not None else ())
        super().__init__(self._render())

    @classmethod
    def from_issues(
        cls, issues: list[Issue] | tuple[Issue, ...], source: str | None
    ) -> ScenarioError:
        """Build an error reporting ``issues[0]`` and carrying all of them.

        Args:
            issues: at least one issue.
            source: the file or label the issues are about.

        Returns:
            The error (not raised).
        """
        first = issues[0]
        return cls(
            first.reason,
            source=source,
            path=first.path,
            value=first.value,
            issues=tuple(issues),
        )

    def _render(self) -> str:
        parts: list[str] = []
        if self.source:
            parts.append(self.source)
        if self.line is not None:
            where = f"line {self.line}"
            if self.column is not None:
                where += f", column {self.column}"
            parts.append(where)
        head = Issue(self.path or "", self.reason, self.value).describe()
        text = ": ".join([*parts, head])
        extra = len(self.issues) - 1
        if extra > 0:
            others = ", ".join(i.path or "<document>" for i in self.issues[1:4])
            more = ", ..." if extra > 3 else ""
            text += f" [+{extra} more: {others}{more}]"
        return text

    def __reduce__(self) -> tuple[Any, ...]:
        # Keep keyword-only state across pickling (multiprocessing sweeps send errors back).
        return (_rebuild, (type(self), self.__dict__.copy()))


def _rebuild(cls: type[ScenarioError], state: dict[str, Any]) -> ScenarioError:
    err = cls.__new__(cls)
    err.__dict__.update(state)
    ValueError.__init__(err, err._render())
    return err


class ScenarioNotFound(ScenarioError):
    """Raised when a scenario name is neither a built-in nor a path to an existing file.

    Attributes:
        name: what was asked for.
        builtins: the built-in scenario names, sorted.
    """

    def __init__(self, name: str, builtins: list[str], suggestion: str | None = None) -> None:
        self.name = name
        self.builtins = list(builtins)
        hint = f" (did you mean {suggestion!r}?)" if suggestion else ""
        listing = ", ".join(self.builtins) or "none"
        super().__init__(
            f"unknown scenario {name!r}{hint}; built-ins: {listing}; or give a path to a .toml file"
        )
