"""Derive Arrow schemas and tables from pydantic record models.

A field's Arrow type follows from its annotation: ``str`` -> string, ``int`` -> int64, ``float`` ->
float64, ``bool`` -> bool, ``bytes`` -> binary, ``list[X]`` -> list<X>, a nested ``BaseModel`` ->
struct, ``X | None`` -> nullable. Narrower types are declared with ``Annotated[..., Arrow(type)]``,
e.g. :data:`Int32`, :data:`Float32`, :data:`F32List`.
"""
from __future__ import annotations

import types
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import pyarrow as pa
from pydantic import BaseModel, ConfigDict
from pydantic.fields import FieldInfo


@dataclass(frozen=True)
class Arrow:
    """Marker in ``Annotated`` that fixes a field's Arrow type."""

    type: pa.DataType


Int32 = Annotated[int, Arrow(pa.int32())]
Float32 = Annotated[float, Arrow(pa.float32())]
F32List = Annotated[list[float], Arrow(pa.list_(pa.float32()))]
# fixed-size lists, as the conventions' output table writes them: list<float32>[2], [3], [4]
F32x2 = Annotated[list[float], Arrow(pa.list_(pa.float32(), 2))]
F32x3 = Annotated[list[float], Arrow(pa.list_(pa.float32(), 3))]
F32x4 = Annotated[list[float], Arrow(pa.list_(pa.float32(), 4))]

_SCALARS: dict[Any, pa.DataType] = {
    str: pa.string(), int: pa.int64(), float: pa.float64(), bool: pa.bool_(), bytes: pa.binary(),
}


def _strip_optional(annotation: Any) -> tuple[Any, bool]:
    origin = get_origin(annotation)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return annotation, False


def arrow_type(annotation: Any) -> pa.DataType:
    """Arrow type of one (non-optional) annotation."""
    if get_origin(annotation) is Annotated:
        base, *meta = get_args(annotation)
        for m in meta:
            if isinstance(m, Arrow):
                return m.type
        return arrow_type(base)
    annotation, _ = _strip_optional(annotation)
    if get_origin(annotation) is Literal:
        return pa.string()
    if annotation in _SCALARS:
        return _SCALARS[annotation]
    origin = get_origin(annotation)
    if origin in (list, tuple, typing.List):
        (item,) = get_args(annotation)[:1]
        return pa.list_(arrow_type(item))
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return pa.struct(list(arrow_schema(annotation)))
    raise TypeError(f"no Arrow type for annotation {annotation!r}")


def _field(name: str, info: FieldInfo) -> pa.Field:
    # pydantic moves ``Annotated`` metadata of a top-level field into ``info.metadata``
    inner, optional = _strip_optional(info.annotation)
    fixed = [m.type for m in info.metadata if isinstance(m, Arrow)]
    return pa.field(name, fixed[0] if fixed else arrow_type(inner), nullable=optional)


def arrow_schema(model: type[BaseModel]) -> pa.Schema:
    """The Arrow schema of a record model, field order kept."""
    return pa.schema([_field(n, f) for n, f in model.model_fields.items()])


class Record(BaseModel):
    """Base of every stored record: strict fields, Arrow round trip."""

    model_config = ConfigDict(extra="forbid", validate_assignment=False, defer_build=True)

    @classmethod
    def arrow_schema(cls) -> pa.Schema:
        return arrow_schema(cls)

    @classmethod
    def to_table(cls, records: list["Record"]) -> pa.Table:
        """Validated records -> Arrow table with the derived schema (an empty list gives 0 rows)."""
        rows = [r.model_dump() for r in records]
        return pa.Table.from_pylist(rows, schema=cls.arrow_schema())

    @classmethod
    def extend(cls, parent: "Record", **fields: Any) -> "Record":
        """This record from its upstream ``parent`` plus the new ``fields``, validated. The parent's
        nested records (a clip's hundreds of hand annotations) are passed as the validated objects
        they are, not dumped to dicts and validated once more at every stage."""
        return cls.model_validate({**dict(parent), **fields})

    @classmethod
    def from_table(cls, table: pa.Table) -> list[Any]:
        """Arrow table -> records, each validated again (columns not in the model are dropped)."""
        names = [n for n in cls.model_fields if n in table.column_names]
        return [cls.model_validate(row) for row in table.select(names).to_pylist()]
