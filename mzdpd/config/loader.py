"""Reading and validating scene files (docs/design.md §8).

:func:`load_scene` reads a TOML file, :func:`parse_scene` validates an already parsed dict; both
return a frozen :class:`~mzdpd.config.schema.Scene` or raise
:class:`~mzdpd.config.errors.ConfigError`, whatever the input, with one line per problem::

    <file>: <key.path> = <value>: <what is allowed>
    <file>: <key.path>: missing; <what is required>
    <file>: <key.path>: unknown key; allowed keys here: <keys>
"""

from __future__ import annotations

import datetime as _dt
import difflib
import json
import math
import os
import re
import tomllib
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import annotated_types
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from mzdpd.config.errors import ConfigError, one_line
from mzdpd.config.schema import Scene, _Problem, _Problems

__all__ = ["format_key_path", "format_value", "load_scene", "parse_scene"]

#: Longest rendering of a value in an error message.
VALUE_WIDTH = 60
_KEY_WIDTH = 40
_BARE_KEY = re.compile(r"[A-Za-z0-9_]+")


# --------------------------------------------------------------------------------------------
# public API


def load_scene(path: str | os.PathLike[str]) -> Scene:
    """Read and validate the scene TOML file at ``path``.

    Relative paths inside the scene (``output_dir``, ``initial_state``, ``model.file``) are
    relative to the current directory, not to the scene file. Raises :class:`ConfigError`.
    """
    try:
        name = os.fspath(path)
    except TypeError:
        raise ConfigError(f"{format_value(path)}: not a file path") from None
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    source = one_line(name)
    try:
        with open(name, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise ConfigError(
            f"{source}: scene file not found (looked for {one_line(os.path.abspath(name))})"
        ) from None
    except IsADirectoryError:
        raise ConfigError(f"{source}: is a directory, not a scene file") from None
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ConfigError(f"{source}: cannot read the scene file ({reason})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{source}: line {line}: not valid UTF-8 (byte {exc.start}); TOML files are UTF-8"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(_toml_error(source, text, exc)) from None
    except RecursionError:  # tomllib recurses once per nesting level of arrays/inline tables
        lines = text.splitlines() or [""]
        worst = max(range(len(lines)), key=lambda i: lines[i].count("[") + lines[i].count("{"))
        raise ConfigError(
            f"{source}: line {worst + 1}: arrays or inline tables nested too deeply to read "
            f"(a scene nests at most {MAX_DEPTH} levels)"
        ) from None
    return parse_scene(data, name)


def parse_scene(data: dict[str, Any], source: str = "<memory>") -> Scene:
    """Validate ``data`` (a dict as :mod:`tomllib` returns it) into a :class:`Scene`.

    ``source`` names the file in error messages and becomes ``scene.source``. Raises
    :class:`ConfigError` for any invalid input, never anything else.
    """
    src = one_line(str(source))
    try:
        if not isinstance(data, dict):
            raise ConfigError(
                f"{src}: (top level) = {format_value(data)}: must be a table of tables "
                "([scene], [system], ...)"
            )
        deep = _too_deep(data)
        if deep is not None:
            raise ConfigError(
                f"{src}: {format_key_path(deep)}: nested too deeply (more than {MAX_DEPTH} levels "
                "of tables and arrays); no scene key takes such a value"
            )
        context: dict[str, Any] = {}
        try:
            scene = Scene.model_validate(data, context=context)
        except ValidationError as exc:
            raise ConfigError(*_messages(exc, src)) from None
        scene._source = str(source)
        return scene
    except ConfigError:
        raise
    except Exception as exc:  # a bug in the schema must still give a clean one-line error
        raise ConfigError(
            f"{src}: (top level): internal error while validating the scene "
            f"({type(exc).__name__}: {str(exc)[:200]}); please report this"
        ) from exc


#: Deepest nesting of tables and arrays a scene may have (the schema needs 4).
MAX_DEPTH = 32


def _too_deep(data: Any) -> tuple | None:
    """The key path at which ``data`` nests deeper than :data:`MAX_DEPTH`, else None
    (iterative, so a deep document cannot exhaust the stack here)."""
    stack: list[tuple[Any, tuple]] = [(data, ())]
    while stack:
        node, path = stack.pop()
        if len(path) > MAX_DEPTH:
            return path[: MAX_DEPTH + 1]
        if isinstance(node, dict):
            stack.extend((v, (*path, k)) for k, v in node.items())
        elif isinstance(node, list | tuple):
            stack.extend((v, (*path, i)) for i, v in enumerate(node))
    return None


# --------------------------------------------------------------------------------------------
# rendering


def format_key_path(path: Sequence[Any]) -> str:
    """A key path as written in TOML: ``dpd.dt``, ``model.pairs."A-B".a``, ``system.box[1]``."""
    out = ""
    for part in path:
        if isinstance(part, int) and not isinstance(part, bool):
            out += f"[{part}]"
            continue
        key = str(part)
        if not _BARE_KEY.fullmatch(key):
            if len(key) > _KEY_WIDTH:
                key = key[: _KEY_WIDTH - 3] + "..."
            key = json.dumps(key, ensure_ascii=False)
        out += f".{key}" if out else key
    return out or "(top level)"


def format_value(value: Any, width: int = VALUE_WIDTH) -> str:
    """``value`` written as in TOML, shortened to ``width`` characters."""
    try:
        text = _render(value, width + 1)
    except Exception:
        text = f"<{type(value).__name__}>"
    text = one_line(text)
    return text if len(text) <= width else text[: width - 3] + "..."


def _render(value: Any, budget: int, depth: int = 0) -> str:
    """TOML-like rendering that stops once ``budget`` characters are written."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        if value.bit_length() > 128:
            return f"<{'-' if value < 0 else ''}integer of {value.bit_length()} bits>"
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value[:budget], ensure_ascii=False)
    if isinstance(value, _dt.date | _dt.time):
        return value.isoformat()
    if isinstance(value, dict | list | tuple):
        if depth >= 4:
            return "{...}" if isinstance(value, dict) else "[...]"
        parts: list[str] = []
        used = 0
        items = value.items() if isinstance(value, dict) else enumerate(value)
        for key, item in items:
            if used > budget:
                parts.append("...")
                break
            text = _render(item, budget - used, depth + 1)
            if isinstance(value, dict):
                text = f"{format_key_path([key])} = {text}"
            parts.append(text)
            used += len(text) + 2
        if isinstance(value, dict):
            return "{ " + ", ".join(parts) + " }" if parts else "{}"
        return "[" + ", ".join(parts) + "]"
    return repr(value)[:budget]


def _line(source: str, path: Sequence[Any], text: str, value: Any = None, show: bool = False):
    where = format_key_path(path)
    if show:
        return f"{source}: {where} = {format_value(value)}: {text}"
    return f"{source}: {where}: {text}"


def _toml_error(source: str, text: str, exc: tomllib.TOMLDecodeError) -> str:
    message = str(exc)
    found = re.search(r"\s*\(at line (\d+), column (\d+)\)$", message)
    if found:
        where = f"line {found.group(1)}, column {found.group(2)}"
        message = message[: found.start()]
    else:
        end = re.search(r"\s*\(at end of document\)$", message)
        if end:
            message = message[: end.start()]
        where = f"line {text.count(chr(10)) + 1} (end of file)"
    return f"{source}: {where}: invalid TOML syntax: {message}"


# --------------------------------------------------------------------------------------------
# pydantic errors -> one-line messages

_TYPE_PHRASES: dict[Any, str] = {
    bool: "true or false",
    int: "an integer",
    float: "a number",
    str: "a string",
    Path: "a non-empty string (a file path)",
}
_CONSTRAINT_ERRORS = frozenset(
    {
        "greater_than",
        "greater_than_equal",
        "less_than",
        "less_than_equal",
        "too_short",
        "too_long",
        "string_pattern_mismatch",
        "string_too_short",
        "string_too_long",
    }
)


def _strip(annotation: Any) -> Any:
    """Remove ``Annotated`` and ``| None`` wrappers."""
    while True:
        origin = get_origin(annotation)
        if origin is Annotated:
            annotation = get_args(annotation)[0]
        elif origin in (Union, types.UnionType):
            args = [a for a in get_args(annotation) if a is not type(None)]
            if len(args) != 1:
                return annotation
            annotation = args[0]
        else:
            return annotation


def _is_model(annotation: Any) -> bool:
    return isinstance(annotation, type) and issubclass(annotation, BaseModel)


def _field(model: type[BaseModel], key: Any) -> FieldInfo | None:
    for name, info in model.model_fields.items():
        if (info.alias or name) == key:
            return info
    return None


def _walk(loc: Sequence[Any]) -> tuple[FieldInfo | None, Any]:
    """The field info of the last field named in ``loc`` and the annotation at ``loc``."""
    annotation: Any = Scene
    info = None
    for part in loc:
        annotation = _strip(annotation)
        origin = get_origin(annotation)
        if _is_model(annotation):
            info = _field(annotation, part)
            if info is None:
                return None, None
            annotation = info.annotation
        elif origin is dict:
            annotation = get_args(annotation)[1]
        elif origin in (tuple, list):
            args = [a for a in get_args(annotation) if a is not Ellipsis]
            if not args:
                return info, None
            index = part if isinstance(part, int) and part < len(args) else 0
            annotation = args[index] if len(args) > 1 else args[0]
        else:
            return info, None
    return info, _strip(annotation)


def _phrase(annotation: Any) -> str:
    if annotation is None:
        return "a valid value"
    if get_origin(annotation) in (Union, types.UnionType):  # e.g. a number or "auto"
        return " or ".join(_phrase(_strip(a)) for a in get_args(annotation))
    if get_origin(annotation) is Literal:
        choices = [json.dumps(c) for c in get_args(annotation)]
        return "one of " + ", ".join(choices) if len(choices) > 1 else choices[0]
    if _is_model(annotation) or get_origin(annotation) is dict:
        return "a table"
    if get_origin(annotation) in (tuple, list):
        return "an array"
    return _TYPE_PHRASES.get(annotation, "a valid value")


def _num(x: Any) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _constraints(info: FieldInfo | None, annotation: Any, kind: str = "") -> list[str]:
    """The limits of a field, each a phrase that follows "must be"."""
    if info is None:
        return []
    parts = []
    for meta in info.metadata:
        if isinstance(meta, annotated_types.Gt):
            parts.append(f"> {_num(meta.gt)}")
        elif isinstance(meta, annotated_types.Ge):
            parts.append(f">= {_num(meta.ge)}")
        elif isinstance(meta, annotated_types.Lt):
            parts.append(f"< {_num(meta.lt)}")
        elif isinstance(meta, annotated_types.Le):
            # the 64-bit bound of integer keys is only worth saying when it is exceeded
            if meta.le < 2**62 or kind == "less_than_equal":
                parts.append(f"<= {_num(meta.le)}")
        elif isinstance(meta, annotated_types.MinLen) and get_origin(annotation) in (tuple, list):
            parts.append(f"with at least {meta.min_length} item(s)")
        elif getattr(meta, "pattern", None):
            parts.append(f"matching {meta.pattern.strip('^$')}")
    return parts


def _explain(kind: str, info: FieldInfo | None, annotation: Any) -> str:
    """'must be ...' for an error of pydantic type ``kind`` at a field."""
    limits = _constraints(info, annotation, kind)
    if kind == "too_short" and get_origin(annotation) in (tuple, list):
        text = "must not be empty"
    elif kind == "string_pattern_mismatch" and limits:
        text = "must be a string " + " and ".join(limits)
    elif kind in _CONSTRAINT_ERRORS and limits:
        text = "must be " + " and ".join(limits)
    else:
        text = f"must be {_phrase(annotation)}"
        if limits and get_origin(annotation) is not Literal:
            text += " " + " and ".join(limits)
    if info is not None and info.description:
        text += f" ({info.description})"
    return text


def _allowed_keys(loc: Sequence[Any]) -> str:
    _, annotation = _walk(loc)
    if not _is_model(annotation):
        return ""
    return ", ".join(info.alias or name for name, info in annotation.model_fields.items())


#: scene keys renamed to the project's one name of the quantity: an old key is refused with a
#: one-line error naming its new name (a silent alias would leave two names in users' scenes)
RENAMED_KEYS = {
    "gamma": "friction_parallel",
    "gamma_perpendicular": "friction_perpendicular",
}


def _messages(exc: ValidationError, source: str) -> list[str]:
    unknown: list[str] = []
    other: list[str] = []
    for err in exc.errors(include_url=False):
        loc = tuple(err["loc"])
        kind = err["type"]
        problem = (err.get("ctx") or {}).get("error")
        if kind == "value_error" and isinstance(problem, _Problem | _Problems):
            base = tuple(p for p in loc if p != "[key]")
            for p in problem.problems if isinstance(problem, _Problems) else [problem]:
                other.append(_line(source, base + p.path, p.text, p.value, p.show_value))
            continue
        if loc and loc[-1] == "[key]":
            loc = loc[:-1]
        if kind == "extra_forbidden":
            allowed = _allowed_keys(loc[:-1])
            text = f"unknown key; allowed keys here: {allowed}" if allowed else "unknown key"
            key = loc[-1] if loc else None
            renamed = RENAMED_KEYS.get(key) if isinstance(key, str) else None
            if renamed is not None and renamed in allowed.split(", "):
                text = f'renamed: write "{renamed}" (the same quantity, amu/ps)'
            elif isinstance(key, str) and allowed:
                close = difflib.get_close_matches(key, allowed.split(", "), n=1)
                if close:
                    text += f'; did you mean "{close[0]}"?'
            unknown.append(_line(source, loc, text))
        elif kind == "invalid_key":
            other.append(_line(source, loc, "keys must be strings"))
        elif kind == "missing":
            info, annotation = _walk(loc)
            required = _explain("", info, annotation).removeprefix("must be ")
            other.append(_line(source, loc, f"missing; required: {required}"))
        else:
            info, annotation = _walk(loc)
            other.append(
                _line(source, loc, _explain(kind, info, annotation), err.get("input"), True)
            )
    return unknown + other or [f"{source}: (top level): invalid scene"]
