"""``docs/config.md``, generated from the root config (:class:`human2afford.config.PipelineConfig`).

Every field, with its dotted name (``keyframes.rest_frames``), its type and bounds, its default and
its description, one section per root section (``[run]``, then each stage), each nested model in a
section of its own below its parent. Regenerate after changing the config::

    python -m human2afford.config_docs > docs/config.md

``tests/human2afford/test_config_docs.py`` fails when the file and this output differ.
"""
from __future__ import annotations

import inspect
import json
import re
import sys
import types
import typing
from typing import Any, Iterator

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from human2afford.config import DROID_STAGE_FIELDS, STAGE_FIELDS, PipelineConfig

REGENERATE = "python -m human2afford.config_docs > docs/config.md"

_HEADER = f"""\
# Configuration reference

<!-- Generated from human2afford/config.py by `{REGENERATE}`; do not edit by hand. -->

Every field of the root config (`human2afford/config.py`, `PipelineConfig`), by its dotted name.
Set fields in a TOML file (`h2a run --config run.toml`), one table per section:

```toml
[keyframes]
rest_frames = 4

[keyframes.hand_model]
tile_grid = 3
```

or on the command line, repeatable, the value in TOML syntax (a bare word is a string):
`--set keyframes.rest_frames=4 --set keyframes.hand_model.tile_grid=3`. The config is validated
once, before any work: an unknown field or a value out of its bounds is a usage error (exit
status 2). `OUT/config.json` holds the resolved config, its hash and each stage's key. Changing a
stage's section recomputes that stage and the stages after it on the next run; `[run]` says how
to run and never changes results. How the stages use their fields:
[architecture.md](architecture.md); the model backends' fields: [backends.md](backends.md);
back to the [README](../README.md).

A default of *unset* means the field is absent (TOML has no null); *required* means a table that
sets the section must give the field.
"""


def _doc(cls: type) -> str:
    """The class docstring as one paragraph (RST literals as Markdown code)."""
    text = inspect.cleandoc(cls.__dict__.get("__doc__") or "")
    return _inline(text)


def _inline(text: str) -> str:
    text = " ".join(text.split())
    return text.replace("``", "`")


def _cell(text: str) -> str:
    return _inline(text).replace("|", "\\|")


def _model_of(annotation: Any) -> tuple[str, type[BaseModel]] | None:
    """A nested model behind a field: ``("", M)`` for ``M`` or ``M | None``, ``(".<name>", M)`` for
    ``dict[str, M]``; None for a plain value."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "", annotation
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
        if len(models) == 1 and len(args) == 2 and type(None) in args:
            return "", models[0]
    if origin is dict and len(args) == 2 and isinstance(args[1], type) and issubclass(args[1], BaseModel):
        return ".<name>", args[1]
    return None


def _type_name(annotation: Any) -> str:
    if annotation is type(None):
        return "none"
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Literal:
        return " \\| ".join(json.dumps(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " \\| ".join(_type_name(a) for a in args)
    if origin is not None:
        name = getattr(origin, "__name__", str(origin))
        return f"{name}[{', '.join(_type_name(a) for a in args)}]"
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


_BOUNDS = (("gt", "> "), ("ge", ">= "), ("lt", "< "), ("le", "<= "))


def _bounds(field: FieldInfo) -> list[str]:
    """The field's constraints (``Field(gt=0, le=1)``, ``min_length``/``max_length``) as text."""
    out, lengths = [], {}
    for meta in field.metadata:
        for attr, sign in _BOUNDS:
            if getattr(meta, attr, None) is not None:
                out.append(sign + _value(getattr(meta, attr)))
        for attr in ("min_length", "max_length"):
            if getattr(meta, attr, None) is not None:
                lengths[attr] = getattr(meta, attr)
    if lengths:
        if lengths.get("min_length") == lengths.get("max_length"):
            out.append(f"length {lengths['min_length']}")
        else:
            out += [f"length {sign}{lengths[k]}" for k, sign in (("min_length", ">= "), ("max_length", "<= "))
                    if k in lengths]
    return out


def _value(v: Any) -> str:
    """A value as TOML writes it."""
    if v is None:
        return "unset"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, BaseModel):
        return "(table)"
    return json.dumps(v, sort_keys=True, default=str)


def _default(field: FieldInfo) -> str:
    if field.is_required():
        return "*required*"
    value = field.default_factory() if field.default_factory is not None else field.default
    if isinstance(value, BaseModel):
        return "(table below)"
    if value is None:
        return "*unset*"
    return f"`{_value(value)}`"


def _description(model: type[BaseModel], name: str, field: FieldInfo) -> str:
    """The field's own description; an inherited field without one is described by the docstring of
    the base model that declares it (``backend``, declared once for every stage)."""
    if field.description:
        return _cell(field.description)
    if name in model.__dict__.get("__annotations__", {}):
        return ""
    for cls in model.__mro__[1:]:
        if name in cls.__dict__.get("__annotations__", {}):
            return _cell(_doc(cls))
    return ""


def _sections(prefix: str, model: type[BaseModel], level: int) -> Iterator[str]:
    """The section of ``model`` at dotted ``prefix``, then those of its nested models."""
    lines = [f"{'#' * level} `{prefix}`", ""]
    doc = _doc(model)
    lines += [f"TOML table `[{prefix}]`, model `{model.__name__}`" + (f": {doc}" if doc else "."), ""]
    lines += ["| field | type | default | description |", "| --- | --- | --- | --- |"]
    nested = []
    for name, field in model.model_fields.items():
        dotted = f"{prefix}.{name}"
        sub = _model_of(field.annotation)
        type_text = "`" + _type_name(field.annotation) + "`"
        bounds = _bounds(field)
        if bounds:
            type_text += ", " + ", ".join(f"`{b}`" for b in bounds)
        description = _description(model, name, field)
        if sub is not None:
            key, sub_model = sub
            see = f"fields: `{dotted}{key}.*` below"
            description = f"{description} ({see})" if description else see[0].upper() + see[1:]
            nested.append((dotted + key, sub_model))
        lines.append(f"| `{dotted}` | {type_text} | {_default(field)} | {description} |")
    yield "\n".join(lines) + "\n"
    for dotted, sub_model in nested:
        yield from _sections(dotted, sub_model, min(level + 1, 4))


_GROUPS = (
    ("How to run", lambda name: name == "run", ""),
    ("The stages of `h2a run`", lambda name: name in STAGE_FIELDS,
     "In the order of the DAG: ingest, keyframes, depth, mask, hand, pose, track, contact, dataset."),
    ("The stages of `h2a convert-droid`", lambda name: name in DROID_STAGE_FIELDS,
     "The DROID converter's stages ([droid.md](droid.md))."),
)


def config_markdown(root: type[BaseModel] = PipelineConfig) -> str:
    """docs/config.md: the header, then a section per root field, grouped as run, the human stages,
    the DROID stages and (should there be any) the other sections."""
    groups = [(title, test, intro, []) for title, test, intro in _GROUPS]
    other: list[str] = []
    for name in root.model_fields:
        for _, test, _, members in groups:
            if test(name):
                members.append(name)
                break
        else:
            other.append(name)
    if other:
        groups.append(("Other sections", lambda name: False, "", other))
    parts = [_HEADER]
    contents = ["## Contents", ""]
    for title, _, intro, members in groups:
        if not members:
            continue
        contents.append(f"- {title}: " + ", ".join(f"[`{m}`](#{_anchor(m)})" for m in members))
    parts.append("\n".join(contents) + "\n")
    for title, _, intro, members in groups:
        if not members:
            continue
        parts.append(f"## {title}\n" + (f"\n{intro}\n" if intro else ""))
        for name in members:
            field = root.model_fields[name]
            sub = _model_of(field.annotation)
            if sub is None:  # a plain root field: its own one-row section
                parts.append(f"### `{name}`\n\n| field | type | default | description |\n| --- | --- | --- | --- |\n"
                             f"| `{name}` | `{_type_name(field.annotation)}` | {_default(field)} | "
                             f"{_description(root, name, field)} |\n")
                continue
            parts.extend(_sections(name, sub[1], 3))
    return "\n".join(parts)


def _anchor(name: str) -> str:
    """GitHub's anchor for a heading `` `name` ``."""
    return re.sub(r"[^a-z0-9_ -]", "", name.lower()).replace(" ", "-")


def main() -> int:
    sys.stdout.write(config_markdown())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
