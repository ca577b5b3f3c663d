"""Finding, reading and writing scenario files.

``load_scenario`` accepts a built-in name (``case1`` ... ``case4``, ``smoke``) or a path to a
TOML file. Built-ins are package data under ``scenarios/builtin/``, read with
``importlib.resources`` so they work from a wheel or a zip as well as from a checkout.

Name resolution: a string that names a built-in is the built-in, even if a file of that name
exists in the working directory (write ``./case1`` to mean the file). A string
``gen:FAMILY:SEED`` or ``gen:FAMILY:SEED:ARENA`` is a generated field
(:func:`scenarios.generate.generate`), drawn again wherever it is loaded, so sweeps and worker
processes need no file. Anything else is a path.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from scenarios.errors import ScenarioError, ScenarioNotFound
from scenarios.schema import Scenario, validate_scenario

__all__ = [
    "builtin_names",
    "dumps_scenario",
    "load_scenario",
    "parse_scenario",
    "scenario_from_dict",
]

_TOML_POSITION = re.compile(r"\s*\(at line (\d+), column (\d+)\)$")
MAX_SCENARIO_BYTES = 4 << 20
"""The largest scenario file read (10,000 peaks, the most a field may have, take ~0.8 MB)."""


def builtin_names() -> list[str]:
    """The names of the built-in scenarios, sorted (``['case1', ..., 'case4', 'smoke']``)."""
    root = resources.files("scenarios").joinpath("builtin")
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | os.PathLike[str]) -> Scenario:
    """Load a built-in scenario by name, or a scenario file by path.

    Args:
        name_or_path: a built-in name (see :func:`builtin_names`), a generated field
            ``gen:FAMILY:SEED[:ARENA]`` (see :mod:`scenarios.generate`) or a path to a TOML
            file. A :class:`os.PathLike` is always a path.

    Returns:
        The validated scenario.

    Raises:
        ScenarioNotFound: a string that is neither a built-in name nor an existing file.
        ScenarioError: a ``gen:`` name that is malformed (family, seed or arena).
        ScenarioError: the file cannot be read, is not valid TOML or fails validation; the
            message names the file, the field and the bad value.
    """
    if isinstance(name_or_path, str) and name_or_path in builtin_names():
        name = name_or_path
        text = resources.files("scenarios").joinpath("builtin", f"{name}.toml").read_text("utf-8")
        return parse_scenario(text, source=f"builtin/{name}.toml")
    if isinstance(name_or_path, str) and name_or_path.startswith("gen:"):
        from scenarios.generate import generate, parse_generated_name

        try:
            family, seed, arena = parse_generated_name(name_or_path)
            return generate(family, seed, arena)
        except ValueError as exc:
            raise ScenarioError(str(exc), source=name_or_path) from None
    path = Path(name_or_path)
    if not path.is_file():
        if isinstance(name_or_path, str) and not _looks_like_path(name_or_path):
            names = builtin_names()
            close = difflib.get_close_matches(name_or_path, names, n=1, cutoff=0.6)
            raise ScenarioNotFound(name_or_path, names, close[0] if close else None)
        reason = "is a directory, not a file" if path.is_dir() else "no such file"
        raise ScenarioError(reason, source=os.fspath(path))
    try:
        size = path.stat().st_size
        if size > MAX_SCENARIO_BYTES:
            raise ScenarioError(
                f"is {size} bytes; a scenario file may have at most {MAX_SCENARIO_BYTES}",
                source=os.fspath(path),
            )
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror or exc}", source=os.fspath(path)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"not UTF-8 text (bad byte at offset {exc.start})", source=os.fspath(path)
        ) from None
    return parse_scenario(text, source=os.fspath(path))


def _looks_like_path(text: str) -> bool:
    return text.endswith(".toml") or os.sep in text or "/" in text or text.startswith(".")


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate a scenario from TOML text.

    Args:
        text: the TOML document.
        source: the file or label named in error messages.

    Returns:
        The validated scenario.

    Raises:
        ScenarioError: a TOML syntax error (with line and column) or a validation failure.
    """
    if len(text) > MAX_SCENARIO_BYTES:
        raise ScenarioError(
            f"is {len(text)} characters; a scenario may have at most {MAX_SCENARIO_BYTES}",
            source=source,
        )
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise ScenarioError(
            "invalid TOML: arrays or tables nested too deeply", source=source
        ) from None
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        line = column = None
        match = _TOML_POSITION.search(message)
        if match:
            line, column = int(match.group(1)), int(match.group(2))
            message = message[: match.start()]
        elif message.endswith("(at end of document)"):
            message = message[: -len("(at end of document)")].rstrip() + " at end of document"
        raise ScenarioError(
            f"invalid TOML: {message}", source=source, line=line, column=column
        ) from None
    return validate_scenario(data, source=source)


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a scenario given as a mapping (the shape of the parsed TOML document).

    Args:
        data: tables and values, e.g. ``Scenario.model_dump()`` or ``tomllib.load(...)``.
        source: the label named in error messages.

    Returns:
        The validated scenario.

    Raises:
        ScenarioError: validation failed; names ``source``, the field and the bad value.
    """
    return validate_scenario(data, source=source)


# --- Writing ----------------------------------------------------------------------------------

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def dumps_scenario(scenario: Scenario) -> str:
    """Render ``scenario`` as a TOML document that :func:`parse_scenario` reads back equal.

    Used to store the exact scenario of a run next to its results. Comments are not kept.

    Args:
        scenario: the scenario.

    Returns:
        TOML text; ``parse_scenario(dumps_scenario(s)) == s``.

    Raises:
        TypeError: ``faults`` holds a value TOML cannot express (e.g. ``None``).
    """
    data = scenario.model_dump()
    lines = [f"{_key(k)} = {_value(data[k])}" for k in ("name", "description", "seed")]
    for table in ("arena", "field", "robots", "mission", "policy", "faults"):
        body = dict(data[table])
        subtables = {k: v for k, v in body.items() if isinstance(v, dict)}
        lines += ["", f"[{table}]"]
        if table == "field":
            peaks = body.pop("peaks")
            lines.append(f"noise_std = {_value(body.pop('noise_std'))}")
            lines.append("peaks = [")
            lines += [f"  {_value(p)}," for p in peaks]
            lines.append("]")
        lines += [f"{_key(k)} = {_value(v)}" for k, v in body.items() if k not in subtables]
        for key, sub in subtables.items():
            lines += ["", f"[{table}.{_key(key)}]"]
            lines += [f"{_key(k)} = {_value(v)}" for k, v in sub.items()]
    return "\n".join(lines) + "\n"


def _key(key: str) -> str:
    return key if _BARE_KEY.match(key) else _string(key)


def _string(text: str) -> str:
    out = ['"']
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)  # shortest repr round-trips exactly
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"TOML cannot express {value!r} (a {type(value).__name__})")
