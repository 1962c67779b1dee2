"""The robot spec schema: one pydantic model per spec table; `validate_spec` checks a parsed
spec against it and raises `RobotSpecError` with our wording of the first error (see
`softsense.robots.spec_messages`), e.g. ``regions[1].shape.radius: must be > 0, got -1``.

The format itself is documented in `softsense.robots.spec`. Every table forbids unknown keys
and is strict (``dim = 2.0`` or ``radius = true`` are refused: TOML and YAML give ints, floats,
bools, strings, lists and tables, which is all a spec holds; specs written in Python may use
tuples, NumPy arrays and NumPy scalars, turned into lists and Python numbers first). Shapes are
a union tagged by ``type``. What depends on ``dim`` (vector lengths, 2D-only polygons, 3D-only
meshes, ``rotate`` as a number or a vector) is fixed by building the models once per dimension
(`schema`). Ranges are the constants of `softsense.sim.model` as ``Field`` bounds.

This module imports pydantic; `softsense.robots.spec` imports it only when a spec is validated.
No ``from __future__ import annotations`` here: the models are built inside `schema` and
pydantic must see their annotations as objects.
"""

import functools
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Literal, Union, get_args

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    model_validator,
)
from pydantic_core import PydanticCustomError

from ..sim.model import MATERIALS
from .errors import RobotSpecError
from .spec_messages import RANGES, describe, locate

__all__ = ["schema", "validate_spec"]


def _fail(message: str, *loc: str | int) -> PydanticCustomError:
    """Our own error, at the validated value's location plus ``loc``."""
    return PydanticCustomError("spec", "{message}", {"message": message, "loc": loc})


# ---------------------------------------------------------------------------------------------
# Value types
# ---------------------------------------------------------------------------------------------

Number = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(allow_inf_nan=False, gt=0)]
Text = Annotated[str, Field(pattern=r"\S")]  # a non-empty string


def _in_range(name: str, positive: bool = False) -> Any:
    """A finite number within ``RANGES[name]`` (and > 0 with ``positive``)."""
    (lo, hi), _ = RANGES[name]
    low = {"gt": 0.0} if positive else {"ge": lo}
    return Annotated[float, Field(allow_inf_nan=False, le=hi, **low)]


def _count_first(low: int, high: int | None = None) -> BeforeValidator:
    """Check a list's length before its items (pydantic checks it after), so that a vector of
    the wrong length is reported as such, not by its first odd entry."""

    def check(v: Any) -> Any:
        if isinstance(v, list) and len(v) < low:
            raise PydanticCustomError(
                "too_short", "too short", {"min_length": low, "actual_length": len(v)}
            )
        if isinstance(v, list) and high is not None and len(v) > high:
            raise PydanticCustomError(
                "too_long", "too long", {"max_length": high, "actual_length": len(v)}
            )
        return v

    return BeforeValidator(check)


def _vector(n: int, *checks: AfterValidator) -> Any:
    """A list of ``n`` finite numbers."""
    return Annotated[(list[Number], Field(min_length=n, max_length=n), _count_first(n, n), *checks)]


def _nonzero(v: list[float]) -> list[float]:
    if np.linalg.norm(v) < 1e-12:
        raise _fail("must be a non-zero vector")
    return v


def _all_positive(v: list[float]) -> list[float]:
    if min(v) <= 0:
        raise _fail(f"must be > 0, got {v}")
    return v


#: A mesh's ``scale``: one number or a 3-vector, > 0.
Scale = Annotated[
    Union[  # noqa: UP007 - one tag per member
        Annotated[Positive, Tag("number")],
        Annotated[_vector(3, AfterValidator(_all_positive)), Tag("vector")],
    ],
    Discriminator(lambda v: "vector" if isinstance(v, list) else "number"),
]


# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------


class Table(BaseModel):
    """A spec table: unknown keys and loose types are errors. Optional fields that have no
    default are None when absent (an explicit null is refused like any other wrong type)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    def given(self) -> dict[str, Any]:
        """The fields the spec sets, by name."""
        return {k: getattr(self, k) for k in self.model_fields_set}


class MaterialTable(Table):
    """``[material]`` or a region's ``material``: each key overrides one of the base's."""

    E: _in_range("E") = None
    nu: _in_range("nu") = None
    density: _in_range("density") = None
    model: Literal[tuple(MATERIALS)] = None


def _shape_tables(dim: int, Vector: Any, Rotate: Any) -> list[type[Table]]:
    """The shape tables a robot of ``dim`` admits (2D: polygon, 3D: mesh)."""

    class ShapeTable(Table):
        """What every shape table has: its ``type`` and an optional turn of the shape alone
        (``rotate`` in degrees, an axis-angle vector in 3D; ``about`` its centre, m)."""

        type: str
        rotate: Rotate = None
        about: Vector = None

        @model_validator(mode="after")
        def _about_needs_rotate(self):
            if self.about is not None and self.rotate is None:
                raise _fail("given without 'rotate'", "about")
            return self

    class BoxTable(ShapeTable):
        """Corners ``lo`` and ``hi`` (m), hi > lo on every axis."""

        type: Literal["box"]
        lo: Vector
        hi: Vector

        @model_validator(mode="after")
        def _hi_above_lo(self):
            if any(h <= lo for lo, h in zip(self.lo, self.hi)):
                raise _fail(f"must be > lo on every axis, got lo={self.lo}, hi={self.hi}", "hi")
            return self

    class BallTable(ShapeTable):
        """``center`` (m) and ``radius`` (m, > 0)."""

        type: Literal["ball"]
        center: Vector
        radius: Positive

    class PolygonTable(ShapeTable):
        """2D only: >= 3 ``vertices`` [x, y] (m) in order, enclosing a non-zero area."""

        type: Literal["polygon"]
        vertices: Annotated[list[_vector(2)], Field(min_length=3), _count_first(3)]

        @model_validator(mode="after")
        def _has_area(self):
            x, y = np.array(self.vertices).T
            if 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) <= 0:
                raise _fail("the polygon has zero area", "vertices")
            return self

    class MeshTable(ShapeTable):
        """3D only: a mesh file's ``path`` (relative to the spec's folder), ``scale`` (> 0,
        number or 3-vector), ``translate`` (m, after scaling), ``require_watertight``."""

        type: Literal["mesh"]
        path: Text
        scale: Scale = 1.0
        translate: _vector(3) = None
        require_watertight: bool = False

    return [BoxTable, BallTable, PolygonTable if dim == 2 else MeshTable]


def _shape_tag(v: Any) -> str | None:
    """The member of the shape union that validates ``v``: its ``type``. A value that is no
    table, or has keys that are not strings, goes to the box table to be refused as such."""
    if not isinstance(v, dict) or not all(isinstance(k, str) for k in v):
        return "box"
    if "type" not in v:
        return None
    return v["type"] if isinstance(v["type"], str) else repr(v["type"])


@functools.cache
def schema(dim: int) -> type[Table]:
    """The model of a whole spec for a robot of ``dim`` (2 or 3)."""
    Vector = _vector(dim)
    Rotate = Number if dim == 2 else _vector(3)  # degrees, or an axis-angle vector in degrees
    tables = [
        Annotated[t, Tag(get_args(t.model_fields["type"].annotation)[0])]
        for t in _shape_tables(dim, Vector, Rotate)
    ]
    Shape = Annotated[Union[tuple(tables)], Discriminator(_shape_tag)]  # noqa: UP007

    class RegionTable(Table):
        """One ``[[regions]]`` entry: exactly one of ``shape``/``union``, its turn, actuator
        ``group`` (-1 passive), ``fiber``, ``material`` overrides and flags."""

        shape: Shape = None
        union: Annotated[list[Shape], Field(min_length=1)] = None
        rotate: Rotate = None
        about: Vector = None
        group: Annotated[int, Field(ge=-1)] = -1
        fiber: _vector(dim, AfterValidator(_nonzero)) = None
        material: MaterialTable = None
        clamped: bool = False
        paint_only: bool = False

        @model_validator(mode="after")
        def _one_shape(self):
            if (self.shape is None) == (self.union is None):
                raise _fail("needs exactly one of 'shape' or 'union'")
            if self.about is not None and self.rotate is None:
                raise _fail("given without 'rotate'", "about")
            return self

    class SpecTable(Table):
        """The whole spec; after its fields, the checks across regions (groups 0..G-1
        without gaps, one phase per group, no paint_only first region)."""

        name: Text
        dim: Annotated[int, Field(ge=2, le=3)]
        spacing: Positive
        regions: Annotated[list[RegionTable], Field(min_length=1)]
        frequency: Positive = 2.0
        amplitude: _in_range("amplitude") = 0.5
        actuation_strength: _in_range("actuation_strength", positive=True) = 2.0e4
        material: MaterialTable = Field(default_factory=MaterialTable)
        phases: list[Number] = None  # degrees, one per actuator group
        meta: dict[str, Any] = Field(default_factory=dict)

        @model_validator(mode="after")
        def _groups_and_phases(self):
            if self.regions[0].paint_only:
                raise _fail(
                    "a paint_only region needs an earlier region to paint over",
                    "regions",
                    0,
                    "paint_only",
                )
            first_use: dict[int, int] = {}
            for i, r in enumerate(self.regions):
                if r.group >= 0:
                    first_use.setdefault(r.group, i)
            used = sorted(first_use)
            for g in range(len(used)):
                if g not in first_use:
                    bad = min(k for k in used if k > g)
                    raise _fail(
                        f"actuator groups must be numbered 0..G-1 without gaps: group {g} is "
                        f"missing (groups used: {used})",
                        "regions",
                        first_use[bad],
                        "group",
                    )
            if self.phases is not None and len(self.phases) != len(used):
                raise _fail(
                    f"expected {len(used)} values (one per actuator group, in degrees), "
                    f"got {len(self.phases)}",
                    "phases",
                )
            return self

    return SpecTable


# ---------------------------------------------------------------------------------------------
# Validation and error messages
# ---------------------------------------------------------------------------------------------


def validate_spec(spec: Any) -> Table:
    """The validated `schema` model of a parsed spec.

    Raises:
        RobotSpecError: the first problem, in reading order (a table's keys before its values,
            fields in the order `allowed` lists them), as ``"path: problem"``.
    """
    if not isinstance(spec, Mapping):
        raise RobotSpecError("", f"expected a table/mapping, got {describe(spec)}")
    try:  # `meta` is free-form: copied as given, as Robot.meta
        data = _plain({k: v for k, v in spec.items() if k != "meta"})
    except RecursionError:
        raise RobotSpecError("", "the spec is nested too deeply") from None
    if "meta" in spec:
        meta = spec["meta"]
        data["meta"] = dict(meta) if isinstance(meta, Mapping) else meta
    dim = data.get("dim")
    dim = dim if type(dim) is int and dim in (2, 3) else 2  # else `dim` is the error reported
    model = schema(dim)
    try:
        return model.model_validate(data)
    except ValidationError as e:
        located = [locate(model, err, dim, spec) for err in e.errors(include_url=False)]
        path, message, _ = min(located, key=lambda x: x[2])
        raise RobotSpecError(path, message) from e


def _plain(v: Any) -> Any:
    """``v`` with mappings as dicts, sequences (tuples, NumPy arrays) as lists and NumPy
    scalars as Python numbers."""
    if isinstance(v, np.ndarray) and v.ndim >= 1:
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Mapping):
        return {_plain(k): _plain(x) for k, x in v.items()}
    if isinstance(v, Sequence) and not isinstance(v, (str, bytes)):
        return [_plain(x) for x in v]
    return v
