"""Pydantic's validation errors of a robot spec in our words: one ``"path: problem"`` per
error (``regions[1].shape.radius: must be > 0, got -1``), with a "did you mean" hint for an
unknown key, and the order in which a person reads the spec to pick the first.

`locate` walks an error's location through the models of `softsense.robots.spec_schema`:
list indices become ``[i]``, the tags of tagged unions (a shape's ``type``) are dropped, and
the table reached gives the keys it allows.
"""

import difflib
import functools
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Union, get_args, get_origin

import numpy as np
from pydantic import BaseModel, Tag

from ..sim.model import (
    ACTUATION_STRENGTH_RANGE,
    DENSITY_RANGE,
    E_RANGE,
    MATERIALS,
    MAX_AMPLITUDE,
    NU_RANGE,
)

__all__ = ["RANGES", "SHAPE_TYPES", "allowed", "describe", "locate"]

SHAPE_TYPES = ("box", "ball", "polygon", "mesh")

#: Field name -> (admitted range, what the number is), for the range messages.
RANGES = {
    "E": (E_RANGE, "Pa (Young's modulus)"),
    "nu": (NU_RANGE, "(the Poisson ratio's range (-1, 0.5) less the margin float32 needs)"),
    "density": (DENSITY_RANGE, "kg/m^3"),
    "amplitude": ((-MAX_AMPLITUDE, MAX_AMPLITUDE), "(times actuation_strength)"),
    "actuation_strength": (ACTUATION_STRENGTH_RANGE, "Pa"),
}


def describe(v: Any) -> str:
    """``"<type> <repr>"`` of a value, the repr cut to 60 characters."""
    text = repr(v)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(v).__name__} {text}"


@functools.cache
def allowed(table: type[BaseModel]) -> tuple[str, ...]:
    """A table's keys as messages list them: required ones first (``type`` aside), then the
    others in the order they are defined."""
    fields = table.model_fields
    required = [k for k, f in fields.items() if f.is_required() and k != "type"]
    return tuple(required + [k for k in fields if k not in required])


def locate(root: type[BaseModel], err: dict, dim: int, raw: Any) -> tuple[str, str, list]:
    """(path, message, reading-order key) of one pydantic error in the spec ``raw`` for ``dim``
    (the message describes the value as given, before NumPy values and tuples became lists)."""
    kind = err["type"]
    loc = list(err["loc"]) + list((err.get("ctx") or {}).get("loc", ()))
    if loc and loc[-1] == "[key]":  # a key of a free-form table (meta) that is not a string
        loc, kind = loc[:-2], "invalid_key"
    ann: Any = root
    path, order = "", []
    table, field = root, None
    for i, comp in enumerate(loc):
        ann = _unwrap(ann)
        if get_origin(ann) is not Union:  # a tag is no key of the spec
            raw = _item(raw, comp)
        last = i == len(loc) - 1
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            table, field = ann, None
            if not isinstance(comp, str):  # a key that is not a string
                order.append((0, -2))
                break
            path = f"{path}.{comp}" if path else comp
            keys = allowed(ann)
            rank = keys.index(comp) if comp in keys else -1
            order.append(
                (0, rank) if last and kind in ("missing", "extra_forbidden") else (1, rank)
            )
            field = comp
            ann = ann.model_fields[comp].annotation if comp in ann.model_fields else Any
        elif get_origin(ann) is list:
            path += f"[{comp}]"
            order.append((1, comp))
            ann, field = get_args(ann)[0], None
        elif get_origin(ann) is Union:  # a tagged union: the tag is no part of the path
            ann = _member(ann, comp)
        else:
            path += f"[{comp!r}]"
            order.append((1, 0))
            ann, field = Any, None
    if kind in ("union_tag_not_found", "union_tag_invalid"):  # a shape table's `type`
        path = f"{path}.type" if path else "type"
    if raw is not _ABSENT and kind not in ("invalid_key", "extra_forbidden"):
        err = {**err, "input": raw}
    return path, _message(err, kind, field, table, dim), order


_ABSENT = object()


def _item(v: Any, key: Any) -> Any:
    """``v[key]`` of a spec as given (a table, a list or an array), or `_ABSENT`."""
    if v is _ABSENT:
        return v
    if isinstance(v, Mapping):
        return v.get(key, _ABSENT)
    if isinstance(key, int) and isinstance(v, (Sequence, np.ndarray)) and not isinstance(v, str):
        return v[key] if 0 <= key < len(v) else _ABSENT
    return _ABSENT


def _unwrap(ann: Any) -> Any:
    while get_origin(ann) is Annotated:
        ann = get_args(ann)[0]
    return ann


def _member(union: Any, tag: Any) -> Any:
    """The member of a tagged union that ``tag`` selects."""
    for arg in get_args(union):
        inner = _unwrap(arg)
        if isinstance(inner, type) and issubclass(inner, BaseModel):
            if get_args(inner.model_fields["type"].annotation) == (tag,):
                return inner
        elif any(isinstance(m, Tag) and m.tag == tag for m in getattr(arg, "__metadata__", ())):
            return arg
    return Any


def _message(err: dict, kind: str, field: str | None, table: type[BaseModel], dim: int) -> str:
    """Our wording of one pydantic error at ``field`` of ``table``."""
    value, ctx = err.get("input"), err.get("ctx") or {}
    got = describe(value)
    if kind == "spec":
        return ctx["message"]
    if kind == "missing":
        return "required field is missing"
    if kind == "extra_forbidden":
        keys = allowed(table)
        close = difflib.get_close_matches(str(err["loc"][-1]), keys, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        return f"unknown field ({hint}allowed: {', '.join(keys)})"
    if kind == "invalid_key":
        return f"keys must be strings, got {got}"
    if kind == "union_tag_not_found":
        return f"required field is missing (one of {', '.join(SHAPE_TYPES)})"
    if kind == "union_tag_invalid":
        tag = value.get("type") if isinstance(value, dict) else value
        if isinstance(tag, str) and tag in ("polygon", "mesh"):
            only = "2D" if tag == "polygon" else "3D"
            return f"{tag!r} is {only} only; this robot has dim = {dim}"
        return f"unknown shape type {tag!r} (expected one of {', '.join(SHAPE_TYPES)})"
    if kind in ("greater_than_equal", "less_than_equal"):
        if field == "dim":
            return f"must be 2 or 3, got {value}"
        if field == "group":
            return f"must be -1 (passive) or >= 0, got {value}"
        if field == "nu" and not -1 < value < 0.5:
            return f"must lie in (-1, 0.5), got {value}"
        (lo, hi), what = RANGES[field]
        return f"must lie in [{lo:g}, {hi:g}] {what}, got {value}"
    if kind == "greater_than":
        return f"must be > 0, got {value}"
    if kind == "finite_number":
        return f"must be finite, got {value}"
    if kind in ("too_short", "too_long"):
        n, count = ctx.get("max_length", ctx.get("min_length")), ctx.get("actual_length")
        if field == "regions":
            return "needs at least one region"
        if field == "union":
            return "needs at least one shape"
        if field == "vertices":
            return f"a polygon needs >= 3 vertices, got {count}"
        return f"expected {n} numbers (dim = {n}), got {count}"
    if kind == "list_type" and field == "rotate" and dim == 3:
        return (
            "in 3D, expected an axis-angle vector [x, y, z] in degrees (direction = axis, "
            f"length = angle), got {got}"
        )
    messages = {
        "float_type": "expected a number",
        "int_type": "expected an integer",
        "bool_type": "expected true or false",
        "string_type": "expected a non-empty string",
        "string_pattern_mismatch": "expected a non-empty string",
        "list_type": "expected a list",
        "dict_type": "expected a table/mapping",
        "model_type": "expected a table/mapping",
        "model_attributes_type": "expected a table/mapping",
    }
    if kind == "literal_error" and field == "model":
        return f"unknown material model {value!r} (expected one of {', '.join(MATERIALS)})"
    if kind in messages:
        return f"{messages[kind]}, got {got}"
    return " ".join(str(err["msg"]).split())
