"""Typed sections of experiment, lab and pose-source files: pydantic models read from a ``Node``.

A section is a ``Section`` (a pydantic v2 model: types, ranges, defaults and one doc line per
field). ``parse(node, Model)`` validates the plain value of a line-aware YAML node and turns the
first validation error into today's one-line ``file:line: field: message``, pointing at the line
of the offending value (or key, for an unknown key, with the nearest valid name).

Validators that need the experiment around them (robot names, the period) read
``info.context["setup"]``, which ``parse`` passes through as ``context``.
"""

from __future__ import annotations

import difflib
import re
import types
import typing
from collections.abc import Mapping
from typing import Annotated, Any, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import ErrorDetails, InitErrorDetails, PydanticCustomError

from hil.config import Node, kind_of
from hil.errors import ConfigError

__all__ = ["Field", "Section", "describe_fields", "error_at", "missing_at", "parse", "unknown_at"]

M = TypeVar("M", bound=BaseModel)


Loc = tuple[str | int, ...]


def error_at(loc: Loc, message: str, value: Any = None) -> ValidationError:
    """An error placed at ``loc`` *below* the field a validator checks (an entry of a mapping,
    an item of a list): raise it inside the validator and ``parse`` reports that entry's own
    line and dotted field."""
    err = PydanticCustomError("hil_config", "{message}", {"message": message})
    return ValidationError.from_exception_data("hil", [InitErrorDetails(type=err, loc=loc,
                                                                         input=value)])


def missing_at(loc: Loc) -> ValidationError:
    """'missing required field' at ``loc`` (a key that a rule across fields requires)."""
    return ValidationError.from_exception_data(
        "hil", [InitErrorDetails(type="missing", loc=loc, input=None)])


def unknown_at(loc: Loc, value: Any = None) -> ValidationError:
    """'unknown key' at ``loc`` (a name that must be one of another section's)."""
    return ValidationError.from_exception_data(
        "hil", [InitErrorDetails(type="extra_forbidden", loc=loc, input=value)])


class Section(BaseModel):
    """Base of every typed section: unknown keys, wrong types and non-finite numbers are errors.

    ``strict``: a string is not a number and ``true`` is not 1. Sequences are ``list[...]`` (a
    strict tuple would refuse YAML's lists). Unknown keys are reported before missing ones, so
    a misspelt required key is named as such (with the nearest valid name), not as missing.
    """

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True,
                              arbitrary_types_allowed=True)

    @model_validator(mode="before")
    @classmethod
    def _unknown_keys_first(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and cls.model_config.get("extra") == "forbid":
            names = set(cls.model_fields) | {f.alias for f in cls.model_fields.values()
                                              if f.alias}
            for key in data:
                if key not in names:
                    raise unknown_at((key,), data[key])
        return data


_TYPE_WORDS = {
    "float_type": "a number", "float_parsing": "a number", "int_type": "an integer",
    "int_parsing": "an integer", "int_from_float": "an integer", "string_type": "a string",
    "bool_type": "true or false", "bool_parsing": "true or false", "list_type": "a list",
    "tuple_type": "a list", "dict_type": "a mapping", "model_type": "a mapping",
    "model_attributes_type": "a mapping", "set_type": "a list",
}


def _num(value: Any) -> str:
    return f"{value:g}" if isinstance(value, int | float) and not isinstance(value, bool) \
        else str(value)


def _choices(expected: str) -> str:
    return ", ".join(sorted(re.findall(r"'([^']*)'", expected)))


def _message(err: ErrorDetails) -> str:
    kind, ctx, value = err["type"], err.get("ctx") or {}, err.get("input")
    if kind == "missing":
        return "missing required field"
    if kind in _TYPE_WORDS:
        return f"expected {_TYPE_WORDS[kind]}, got {kind_of(value)}"
    if kind == "finite_number":
        return "expected a finite number"
    bounds = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"),
              "less_than": ("<", "lt"), "less_than_equal": ("<=", "le")}
    if kind in bounds:
        op, key = bounds[kind]
        return f"must be {op} {_num(ctx.get(key))}, got {_num(value)}"
    if kind == "literal_error":
        return f"'{value}' is not one of {_choices(str(ctx.get('expected', '')))}"
    if kind == "union_tag_invalid":
        return f"'{ctx.get('tag')}' is not one of {_choices(str(ctx.get('expected_tags', '')))}"
    if kind in ("too_short", "too_long"):
        n = ctx.get("min_length") if kind == "too_short" else ctx.get("max_length")
        return f"expected {'at least' if kind == 'too_short' else 'at most'} {n} items, got " \
               f"{ctx.get('actual_length')}"
    if kind == "string_pattern_mismatch":
        return f"'{value}' does not match {ctx.get('pattern')}"
    msg = err["msg"]
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    return msg


def _unwrap(tp: Any) -> list[Any]:
    """The model/container types an annotation can hold (Optional, Annotated, unions unwrapped)."""
    origin = get_origin(tp)
    if origin is Annotated:
        return _unwrap(get_args(tp)[0])
    if origin is Union or origin is types.UnionType:
        return [t for a in get_args(tp) for t in _unwrap(a)]
    return [tp]


def _tags(tp: type[BaseModel]) -> tuple[Any, ...]:
    field = tp.model_fields.get("kind")
    return get_args(field.annotation) if field is not None else ()


def _model_at(model: type[BaseModel], loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The model class a location ends in (for the names an unknown key is compared with)."""
    current: list[Any] = [model]
    for part in loc:
        nxt: list[Any] = []
        for tp in current:
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                field = typing.cast(type[BaseModel], tp).model_fields.get(str(part))
                if field is not None:
                    nxt.extend(_unwrap(field.annotation))
            elif get_origin(tp) in (dict, Mapping, typing.Mapping):
                nxt.extend(_unwrap(get_args(tp)[1]))
            elif get_origin(tp) in (list, tuple):
                nxt.extend(_unwrap(get_args(tp)[0]))
        # a discriminated union's tag in the location (pose_source → 'camera') picks a member
        tagged = [t for t in current if isinstance(t, type) and issubclass(t, BaseModel)
                  and part in _tags(t)]
        current = nxt or tagged
        if not current:
            return None
    for tp in current:
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            return tp
    return None


def _locate(node: Node, loc: tuple[Any, ...]) -> tuple[Node, tuple[Any, ...]]:
    """Walk ``loc`` down the node tree; return the deepest node reached and what is left."""
    rest = list(loc)
    while rest:
        part = rest[0]
        child = node.child(part)
        if child is None:
            # a union tag or a validator's name in the location: skip it if the next part fits
            if len(rest) > 1 and node.child(rest[1]) is not None:
                rest.pop(0)
                continue
            break
        node = child
        rest.pop(0)
    return node, tuple(rest)


def _error(node: Node, model: type[BaseModel], err: ErrorDetails) -> ConfigError:
    loc = tuple(err["loc"])
    target, rest = _locate(node, loc)
    field = target.path
    for part in rest:
        field = f"{field}[{part}]" if isinstance(part, int) else \
            (f"{field}.{part}" if field else str(part))
    message = _message(err)
    line = target.line
    if err["type"] == "extra_forbidden":
        parent, _ = _locate(node, loc[:-1])
        line = parent.key_line(loc[-1], target.line)
        owner = _model_at(model, loc[:-1])
        names = set(owner.model_fields) if owner is not None else set()
        hint = difflib.get_close_matches(str(loc[-1]), sorted(names), n=1, cutoff=0.6)
        message = "unknown key" + (f" (did you mean '{hint[0]}'?)" if hint else "")
    elif err["type"] == "union_tag_not_found":
        key = str((err.get("ctx") or {}).get("discriminator", "kind")).strip("'")
        message, field = "missing required field", f"{field}.{key}" if field else key
    elif err["type"] == "union_tag_invalid" and target.child("kind") is not None:
        kind_node = target.child("kind")
        assert kind_node is not None
        line, field = kind_node.line, kind_node.path
    return ConfigError(message, file=target.file, line=line, field=field)


def parse(node: Node, model: type[M], *, context: Mapping[str, Any] | None = None) -> M:
    """Validate ``node``'s value as ``model``; the first error becomes a one-line ConfigError."""
    try:
        return model.model_validate(node.plain(), context=dict(context or {}))
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        raise _error(node, model, errors[0]) from None


def describe_fields(model: type[BaseModel], prefix: str = "") -> list[tuple[str, str, str, str]]:
    """Every key of ``model`` (nested sections expanded): (key, type, default, doc line)."""
    rows: list[tuple[str, str, str, str]] = []
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        ann = field.annotation
        default = "required" if field.is_required() else _default_text(field)
        rows.append((key, _type_text(ann), default, (field.description or "").strip()))
        for sub in _unwrap(ann):
            if get_origin(sub) in (dict, Mapping, typing.Mapping):
                inner = [t for t in _unwrap(get_args(sub)[1])
                         if isinstance(t, type) and issubclass(t, BaseModel)]
                for t in inner:
                    rows.extend(describe_fields(t, f"{key}.<name>."))
            elif get_origin(sub) is list:
                inner = [t for t in _unwrap(get_args(sub)[0])
                         if isinstance(t, type) and issubclass(t, BaseModel)]
                for t in inner:
                    rows.extend(describe_fields(t, f"{key}[]."))
            elif isinstance(sub, type) and issubclass(sub, BaseModel):
                rows.extend(describe_fields(sub, f"{key}."))
    return rows


def _default_text(field: Any) -> str:
    if field.default_factory is not None:
        try:
            value = field.default_factory()
        except TypeError:
            return "(computed)"
    else:
        value = field.default
    if isinstance(value, BaseModel):
        return "(defaults below)"
    if value is None:
        return "none"
    return repr(value) if isinstance(value, str) else str(value)


def _type_text(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Annotated:
        return _type_text(get_args(tp)[0])
    if origin is Union or origin is types.UnionType:
        args = [a for a in get_args(tp) if a is not type(None)]
        text = " | ".join(_type_text(a) for a in args)
        return f"{text} (optional)" if len(args) < len(get_args(tp)) else text
    if origin is typing.Literal:
        return " | ".join(repr(a) for a in get_args(tp))
    if origin in (list, tuple):
        items = get_args(tp)
        return f"list of {_type_text(items[0])}" if items else "list"
    if origin in (dict, Mapping, typing.Mapping):
        return f"mapping of {_type_text(get_args(tp)[1])}"
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return "mapping"
    return {float: "number", int: "integer", str: "string", bool: "true/false"}.get(
        tp, getattr(tp, "__name__", str(tp)))
