"""Reading a settings file and naming its problems in the file's own terms.

:func:`read_yaml` parses a file (bounded: :mod:`orthod.yamlio`) and maps
each field path to its line; :func:`validation_problems` turns a pydantic
error into (field path, line, reason) problems, which a
:class:`orthod.errors.ConfigError` prints one a line. Used by every loader:
campaign, bench and analysis files (:mod:`orthod.config`), studies, re-analysis.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from orthod.errors import ConfigError
from orthod.yamlio import YamlRefused, load_yaml


def _line_map(node: yaml.Node, path: tuple = (), out: dict | None = None) -> dict:
    """Field path → 1-based line of its key (or item) in the YAML text."""
    out = {} if out is None else out
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            p = (*path, key.value)
            out[p] = key.start_mark.line + 1
            _line_map(value, p, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            p = (*path, i)
            out[p] = item.start_mark.line + 1
            _line_map(item, p, out)
    return out


def read_yaml(path: Path) -> tuple[Any, dict]:
    """Parse a YAML file; returns (data, line map). Errors name the file and line."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(path), [("", None, "file not found")]) from None
    except IsADirectoryError:
        raise ConfigError(str(path), [("", None, "is a directory, not a file")]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), [("", None, f"cannot read: {exc}")]) from None
    try:
        data, node = load_yaml(text)  # bounded: size, aliases, duplicate keys
    except YamlRefused as exc:
        mark = exc.problem_mark
        raise ConfigError(
            str(path), [("", mark.line + 1 if mark is not None else None, exc.problem)]
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        reason = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(str(path), [("", line, f"YAML syntax error: {reason}")]) from None
    return data, (_line_map(node) if node is not None else {})


def format_loc(loc: tuple, data: Any) -> tuple[tuple, str]:
    """Turn a pydantic error location into the path of the field in the data.

    Pydantic puts labels into locations that are not keys of the file: the
    tag of a tagged union (the section's ``driver``) and validator names.
    Walking the data alongside tells them apart.
    """
    path: list = []
    cur = data
    for part in loc:
        if isinstance(cur, dict) and part not in cur and part == cur.get("driver"):
            continue  # tagged-union label
        if isinstance(part, str) and part.startswith(("function-", "tagged-union[", "union[")):
            continue
        if isinstance(part, str) and not isinstance(cur, dict):
            # a union member's label (``literal['x','y','z']``, ``tuple[…]``): only a
            # mapping has string keys, so it is no field of the file
            continue
        path.append(part)
        if isinstance(cur, dict):
            cur = cur.get(part)
        elif isinstance(cur, list) and isinstance(part, int) and 0 <= part < len(cur):
            cur = cur[part]
        else:
            cur = None
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return tuple(path), text


def validation_problems(
    exc: ValidationError, data: Any, lines: dict, prefix: tuple = ()
) -> list[tuple[str, int | None, str]]:
    """A pydantic error as (field path, line, reason) problems for a ConfigError.

    ``prefix``: the key path of ``data`` in its file (a section validated alone).
    Reasons in the file's terms: "unknown key", "unknown driver …", a union
    field's alternatives joined into one message.
    """
    problems: list[tuple[str, int | None, str]] = []
    prev_loc: dict[int, tuple] = {}
    for err in exc.errors():
        path, text = format_loc(tuple(err["loc"]), data)
        line = None
        for n in range(len(path), -1, -1):
            line = lines.get((*prefix, *path[:n]))
            if line:
                break
        reason = err["msg"]
        if err["type"] == "extra_forbidden":
            reason = "unknown key"
        elif err["type"] == "union_tag_invalid":
            ctx = err.get("ctx", {})
            reason = f"unknown driver {ctx.get('tag')!r} (known: {ctx.get('expected_tags')})"
            if path and path[-1] != "driver":
                text = f"{text}.driver"
        elif reason.startswith("Value error, "):
            reason = reason[len("Value error, ") :]
        full = ".".join(str(p) for p in prefix)
        if full and text:
            text = f"{full}.{text}"
        elif full:
            text = full
        same = next((i for i, p in enumerate(problems) if p[0] == text), None)
        if same is not None and err["loc"] != prev_loc.get(same) and _is_union(err["loc"]):
            # one union field, one message: "should be 'x', 'y' or 'z', or a valid tuple"
            also = reason[:1].lower() + reason[1:]
            problems[same] = (text, problems[same][1], f"{problems[same][2]}, or {also}")
            continue
        prev_loc[len(problems)] = err["loc"]
        problems.append((text, line, reason))
    return problems


def _is_union(loc: tuple) -> bool:
    return any(isinstance(p, str) and ("[" in p or p.startswith("literal")) for p in loc)


def validate_file(model: type[BaseModel], data: Any, path: Path, lines: dict) -> Any:
    """``data`` (a file's top level) validated as ``model``; problems as one ConfigError."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), [("", 1, "expected a mapping of keys at the top level")])
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(str(path), validation_problems(exc, data, lines)) from None
