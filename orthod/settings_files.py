"""Reading a settings file and naming its problems in the file's own terms.

:func:`read_yaml` parses a file (bounded: :mod:`orthod.yamlio`) and maps
each field path to its line; :func:`validation_problems` turns a pydantic
error into (field path, line, reason) problems, which a
:class:`orthod.errors.ConfigError` prints one a line. Used by every loader:
campaign, bench and analysis files (:mod:`orthod.config`), studies, re-analysis.
"""

from __future__ import annotations

import types
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, GetCoreSchemaHandler, GetJsonSchemaHandler, ValidationError
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema, core_schema

from orthod.errors import ConfigError
from orthod.safe_read import UnreadableFile, read_text
from orthod.yamlio import YamlRefused, load_yaml

#: a field's key path in its file: mapping keys and list indices
FieldPath = tuple[str | int, ...]
#: field path → 1-based line of its key (or item) in the file
LineMap = dict[FieldPath, int]
#: the problems a ConfigError prints: (field path text, line, reason)
Problem = tuple[str, int | None, str]

M = TypeVar("M", bound=BaseModel)


class LazyModel:
    """A field validated by a model that is imported when a value needs it: a
    backend's section of a file (a bench file's ``sim:``), whose model lives in
    the backend and must not be loaded with the file format itself.

    Use as ``Annotated[Any, LazyModel(load, name)]``, ``load()`` returning the
    model class (importing it there), ``name`` unique among lazy fields. The value is validated by that model exactly
    as if the field were declared with it — pydantic merges the model's errors
    under the field's path, so messages, paths and lines are the same —, it
    serialises as that model does, ``model_json_schema`` shows the model (a
    ``$ref`` to it in ``$defs``), and :func:`bool_problems` walks into it.
    """

    def __init__(self, load: Callable[[], type[BaseModel]], name: str) -> None:
        self._load = load
        self.name = name

    def model(self) -> type[BaseModel]:
        """The model (imported on the first call)."""
        return self._load()

    def _validate(self, value: Any) -> BaseModel:
        return self.model().model_validate(value)

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> CoreSchema:
        # serialised as Any: pydantic serialises the model instance with its own
        # schema, passing on mode, exclude_none and by_alias. The ref makes the JSON
        # schema what a field declared with the model has (no title of its own)
        return core_schema.no_info_plain_validator_function(
            self._validate, ref=f"orthod.settings_files.LazyModel:{self.name}"
        )

    def __get_pydantic_json_schema__(
        self, schema: CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        inner = self.model().__pydantic_core_schema__
        ref = core_schema.definition_reference_schema(str(inner["ref"]))
        return handler(core_schema.definitions_schema(ref, [inner]))


def _lazy_model(tp: Any) -> type[BaseModel] | None:
    """The model of an ``Annotated[…, LazyModel(…)]`` type, else None."""
    if get_origin(tp) is Annotated:
        for meta in get_args(tp)[1:]:
            if isinstance(meta, LazyModel):
                return meta.model()
    return None


def _line_map(node: yaml.Node, path: FieldPath = (), out: LineMap | None = None) -> LineMap:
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


def read_yaml(path: Path) -> tuple[Any, LineMap]:
    """Parse a YAML file; returns (data, line map). Errors name the file and line."""
    try:
        # bounded: a FIFO, a device or a huge file is refused before it is read
        text = read_text(path, "settings")
    except UnreadableFile as exc:
        raise ConfigError(exc.path, [("", None, exc.reason)]) from None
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


def format_loc(loc: FieldPath, data: Any) -> tuple[FieldPath, str]:
    """Turn a pydantic error location into the path of the field in the data.

    Pydantic puts labels into locations that are not keys of the file: the
    tag of a tagged union (the section's ``driver``) and validator names.
    Walking the data alongside tells them apart.
    """
    path: list[str | int] = []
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
    exc: ValidationError, data: Any, lines: LineMap, prefix: FieldPath = ()
) -> list[Problem]:
    """A pydantic error as (field path, line, reason) problems for a ConfigError.

    ``prefix``: the key path of ``data`` in its file (a section validated alone).
    Reasons in the file's terms: "unknown key", "unknown driver …", a union
    field's alternatives joined into one message.
    """
    problems: list[Problem] = []
    prev_loc: dict[int, FieldPath] = {}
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


def _is_union(loc: FieldPath) -> bool:
    return any(isinstance(p, str) and ("[" in p or p.startswith("literal")) for p in loc)


def _admits_bool(tp: Any) -> bool:
    """Whether a field of type ``tp`` may hold a boolean (bool, Any, a Literal of one)."""
    if tp is bool or tp is Any or tp is object:
        return True
    origin = get_origin(tp)
    if origin is Annotated:
        return _admits_bool(get_args(tp)[0])
    if origin is Literal:
        return any(isinstance(v, bool) for v in get_args(tp))
    if origin in (Union, types.UnionType):
        return any(_admits_bool(a) for a in get_args(tp))
    return False


def _bools_as_numbers(tp: Any, value: Any, path: tuple[Any, ...]) -> Iterator[tuple[Any, ...]]:
    """Paths in ``value`` where a boolean stands for something that is not one.

    YAML 1.1 reads ``on``/``off``/``yes``/``no`` as booleans, and pydantic's lax
    mode then takes ``True`` for 1 (``samples_per_point: on``) or 1.0 mm
    (``step_mm: yes``), and ``Literal[1, -1]`` matches ``True`` even in strict
    mode. The walk follows the model's own annotations (nested models, unions,
    tuples, lists, dicts) so that only a field declared ``bool`` (or Any) takes one.
    """
    if isinstance(value, bool):
        if not _admits_bool(tp):
            yield path
        return
    origin = get_origin(tp)
    lazy = _lazy_model(tp)
    if lazy is not None:
        yield from _bools_as_numbers(lazy, value, path)
    elif origin is Annotated:
        yield from _bools_as_numbers(get_args(tp)[0], value, path)
    elif origin in (Union, types.UnionType):
        members = [a for a in _flat_union(tp) if a is not type(None)]
        if isinstance(value, dict):
            models = [m for m in members if isinstance(m, type) and issubclass(m, BaseModel)]
            tagged = [m for m in models if _tag_matches(m, value)]
            chosen = tagged[:1] or models[:1] or [m for m in members if get_origin(m) is dict][:1]
        elif isinstance(value, list):
            chosen = [m for m in members if get_origin(m) in (list, tuple, set, frozenset)][:1]
        else:
            chosen = []
        for member in chosen:
            yield from _bools_as_numbers(member, value, path)
    elif isinstance(tp, type) and issubclass(tp, BaseModel) and isinstance(value, dict):
        fields = {f.alias or name: f for name, f in tp.model_fields.items()}
        fields.update(tp.model_fields)
        for key, item in value.items():
            field = fields.get(key)
            if field is not None:
                yield from _bools_as_numbers(field.annotation, item, (*path, key))
    elif origin in (list, set, frozenset) and isinstance(value, list):
        (item_tp,) = get_args(tp) or (Any,)
        for i, item in enumerate(value):
            yield from _bools_as_numbers(item_tp, item, (*path, i))
    elif origin is tuple and isinstance(value, list):
        args = get_args(tp)
        for i, item in enumerate(value):
            if len(args) == 2 and args[1] is Ellipsis:
                item_tp = args[0]
            elif i < len(args):
                item_tp = args[i]
            else:
                break
            yield from _bools_as_numbers(item_tp, item, (*path, i))
    elif origin is dict and isinstance(value, dict):
        args = get_args(tp)
        value_tp = args[1] if len(args) == 2 else Any
        for key, item in value.items():
            yield from _bools_as_numbers(value_tp, item, (*path, key))


def _flat_union(tp: Any) -> list[Any]:
    """The members of a union, with Annotated unwrapped and nested unions flattened."""
    out: list[Any] = []
    for member in get_args(tp):
        while get_origin(member) is Annotated:
            member = _lazy_model(member) or get_args(member)[0]
        if get_origin(member) in (Union, types.UnionType):
            out.extend(_flat_union(member))
        else:
            out.append(member)
    return out


def _tag_matches(model: type[BaseModel], value: dict[Any, Any]) -> bool:
    """Whether ``value`` names ``model`` by its ``driver`` (or ``study``) tag."""
    for tag in ("driver", "study", "method"):
        field = model.model_fields.get(tag)
        if field is not None and get_origin(field.annotation) is Literal:
            return value.get(tag) in get_args(field.annotation)
    return False


def path_text(path: tuple[Any, ...]) -> str:
    """A key path as the error texts write it: ``("trajectories", 2, "start_mm")`` →
    ``trajectories[2].start_mm``."""
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def line_of(lines: Mapping[tuple[Any, ...], int], path: tuple[Any, ...]) -> int | None:
    """The line of the field at ``path``, else of the nearest enclosing field that has one."""
    return next((lines[path[:n]] for n in range(len(path), 0, -1) if path[:n] in lines), None)


def nul_problems(data: Any, lines: LineMap, prefix: tuple[Any, ...] = ()) -> list[Problem]:
    """(field path, line, reason) for every text value holding a NUL character:
    no name, path or port of orthod's files can (the system refuses such paths)."""
    out: list[Problem] = []

    def walk(value: Any, path: tuple[Any, ...]) -> None:
        if isinstance(value, str):
            if "\0" in value:
                full = (*prefix, *path)
                out.append((path_text(full), line_of(lines, full), "a NUL character in text"))
        elif isinstance(value, dict):
            for key, item in value.items():
                walk(item, (*path, key))
        elif isinstance(value, list):
            for i, item in enumerate(value):
                walk(item, (*path, i))

    walk(data, ())
    return out


def bool_problems(
    model: type[BaseModel], data: Any, lines: LineMap, prefix: tuple[Any, ...] = ()
) -> list[Problem]:
    """(field path, line, reason) for every boolean given where ``model`` wants a number
    or a word: ``samples_per_point: on`` is refused, not read as 1."""
    problems: list[Problem] = []
    for path in _bools_as_numbers(model, data, ()):
        full = (*prefix, *path)
        problems.append(
            (
                path_text(full),
                line_of(lines, full),
                "a boolean (YAML reads yes/no/on/off/true/false as one) where a number "
                "or a word is expected; write the value itself",
            )
        )
    return problems


def validate_file(model: type[M], data: Any, path: Path, lines: LineMap) -> M:
    """``data`` (a file's top level) validated as ``model``; problems as one ConfigError."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), [("", 1, "expected a mapping of keys at the top level")])
    return validate_section(model, data, path, lines)


def validate_section(
    model: type[M], data: Any, path: Path, lines: LineMap, prefix: tuple[Any, ...] = ()
) -> M:
    """``data`` (the part of a file at key path ``prefix``) validated as ``model``:
    booleans standing for numbers refused first, then pydantic's problems."""
    refused = nul_problems(data, lines, prefix) + bool_problems(model, data, lines, prefix)
    if refused:
        raise ConfigError(str(path), refused)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(str(path), validation_problems(exc, data, lines, prefix)) from None
