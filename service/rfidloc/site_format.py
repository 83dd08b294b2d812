"""The site-format reference (docs/site-format.md), generated from the pydantic models.

``python -m rfidloc.site_format docs/site-format.md`` writes it; a test fails when the file
and the models disagree. Everything is read from the schema: each model reachable from
:class:`rfidloc.sites.Site` (its docstring, and per field the type, default, constraints and
description), the unit from the field's name (the project's ``_m``, ``_s``, ``_dbm``, ...
suffixes), and for every estimator kind in the registry (:data:`rfidloc.estimation.ESTIMATORS`)
the fields of its config class that ``estimator.params`` and ``variants[].params`` may set.
"""

from __future__ import annotations

import inspect
import json
import re
import sys
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from rfidloc.sites import Site

COMMAND = "python -m rfidloc.site_format docs/site-format.md"

#: Units by field-name suffix (the naming convention of every model in the project).
UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_per_m2", "1/m²"),
    ("_dbm", "dBm"),
    ("_db", "dB"),
    ("_mhz", "MHz"),
    ("_hz", "Hz"),
    ("_deg", "deg"),
    ("_rad", "rad"),
    ("_mm", "mm"),
    ("_m", "m"),
    ("_s", "s"),
)
#: Units of the bare coordinate names (ROS conventions: metres and radians).
UNIT_NAMES = {"x": "m", "y": "m", "z": "m", "origin_x": "m", "origin_y": "m", "theta": "rad"}

#: JSON-schema constraint keywords and how the table writes them.
CONSTRAINTS = {
    "minimum": ">= {}",
    "exclusiveMinimum": "> {}",
    "maximum": "<= {}",
    "exclusiveMaximum": "< {}",
    "multipleOf": "multiple of {}",
    "minLength": "at least {} characters",
    "maxLength": "at most {} characters",
    "minItems": "at least {} items",
    "maxItems": "at most {} items",
    "pattern": "matches `{}`",
}


def unit_of(name: str) -> str:
    """The unit a field's name declares, or an empty string."""
    if name in UNIT_NAMES:
        return UNIT_NAMES[name]
    return next((unit for suffix, unit in UNIT_SUFFIXES if name.endswith(suffix)), "")


def _models_in(annotation: Any) -> Iterator[type[BaseModel]]:
    """The pydantic models an annotation mentions (through lists, unions, Annotated, ...)."""
    if inspect.isclass(annotation) and issubclass(annotation, BaseModel):
        yield annotation
        return
    for arg in typing.get_args(annotation):
        yield from _models_in(arg)


def reachable_models(root: type[BaseModel]) -> list[type[BaseModel]]:
    """``root`` and every model its fields reach, breadth first (the order of the document)."""
    seen: list[type[BaseModel]] = [root]
    i = 0
    while i < len(seen):
        for field in seen[i].model_fields.values():
            for model in _models_in(field.annotation):
                if model not in seen:
                    seen.append(model)
        i += 1
    return seen


def _type_text(schema: dict[str, Any]) -> str:
    """A short type from a field's JSON schema: ``number``, ``list of ReaderSpec``, ..."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#{name.lower()})"
    if "const" in schema:
        return f"`{json.dumps(schema['const'])}`"
    if "enum" in schema:
        return " or ".join(f"`{json.dumps(v)}`" for v in schema["enum"])
    for key in ("anyOf", "oneOf"):
        if key in schema:
            parts = [_type_text(s) for s in schema[key]]
            return " or ".join(dict.fromkeys(parts))
    kind = schema.get("type")
    if kind == "array" and "prefixItems" in schema:  # a tuple
        return "(" + ", ".join(_type_text(s) for s in schema["prefixItems"]) + ")"
    if kind == "array":
        return f"list of {_type_text(schema.get('items', {}))}"
    if kind == "object":
        values = schema.get("additionalProperties")
        if isinstance(values, dict) and values:
            return f"mapping to {_type_text(values)}"
        return "mapping"
    return str(kind or "any")


def _constraints(schema: dict[str, Any]) -> list[str]:
    out = [fmt.format(schema[key]) for key, fmt in CONSTRAINTS.items() if key in schema]
    for key in ("anyOf", "oneOf"):
        for sub in schema.get(key, []):
            out += _constraints(sub)
    items = schema.get("items")
    if isinstance(items, dict):
        out += [f"each {c}" for c in _constraints(items)]
    return out


def _default_text(field: FieldInfo) -> str:
    if field.default_factory is not None:
        try:
            value = field.default_factory()  # type: ignore[call-arg]
        except TypeError:  # a factory that needs the validated data
            return "(computed)"
    elif field.default is PydanticUndefined:
        return "**required**"
    else:
        value = field.default
    if isinstance(value, BaseModel):
        value = value.model_dump(mode="json")
    if value is None:
        return "unset"
    return f"`{json.dumps(value, default=str)}`"


def _cell(text: str) -> str:
    """One table cell: one line, reST literals as Markdown code, pipes escaped."""
    text = re.sub(r":(?:class|func|meth|mod|data|attr):`~?([^`]+)`", r"`\1`", text)
    return " ".join(text.split()).replace("``", "`").replace("|", "\\|")


def model_table(model: type[BaseModel], shown_name: str | None = None) -> str:
    """Markdown: the model's docstring, then field, type, default, unit, constraints, meaning."""
    schema = model.model_json_schema()
    props = schema.get("properties", {})
    doc = inspect.getdoc(model) or ""
    lines = [f"### {shown_name or model.__name__}", ""]
    if doc and not doc.startswith(("Usage docs:", "A base class")):
        lines += [_cell(doc), ""]
    lines += [
        "| field | type | default | unit | constraints | meaning |",
        "|---|---|---|---|---|---|",
    ]
    for name, field in model.model_fields.items():
        key = field.alias or name
        sub = props.get(key, {})
        constraints = ", ".join(dict.fromkeys(_constraints(sub)))
        meaning = field.description or sub.get("description", "")
        lines.append(
            f"| `{key}` | {_cell(_type_text(sub))} | {_cell(_default_text(field))} | "
            f"{unit_of(name)} | {_cell(constraints)} | {_cell(meaning)} |"
        )
    return "\n".join(lines)


def _estimator_configs() -> dict[str, type[BaseModel]]:
    """Each registered estimator kind's config class: the fields ``params`` may set."""
    from rfidloc.estimation import ESTIMATORS

    return {kind: plugin.config_class for kind, plugin in ESTIMATORS.items()}


def document() -> str:
    """The whole of docs/site-format.md."""
    models = reachable_models(Site)
    parts = [
        "# Site format",
        "",
        f"Generated from the site schema by `{COMMAND}`; a test fails when this file and the "
        "schema disagree. A site document is YAML (or JSON) loaded by `rfidloc serve --site "
        "FILE` and `rfidloc sites apply FILE`, or sent as JSON to `PUT /api/v1/sites/{site}`. "
        "Samples: `examples/sites/`.",
        "",
        "Unknown fields are refused everywhere (a typo is an error, not ignored); an error "
        "names the field (`readers.0.antennas: Field required`) or the file, line and column "
        "of a YAML syntax error. Checks across fields (ids used twice, a robot without "
        "readers, an unknown floor map or reader) are described in each section's text and "
        "reported the same way. Units follow ROS: metres, radians, seconds, unix time.",
        "",
        "## Sections",
        "",
        *[f"- [{m.__name__}](#{m.__name__.lower()})" for m in models],
        "",
        "## Site and its parts",
        "",
    ]
    parts += [model_table(m) + "\n" for m in models]
    configs = _estimator_configs()
    parts += [
        "## Estimator parameters",
        "",
        "The estimator kinds a `kind` field may name are the registered ones: "
        + ", ".join(f"`{kind}`" for kind in configs)
        + ". `estimator.params` (of a robot's estimator or an object) and `variants[].params` "
        "override fields of the estimator's own config; a variant's params are applied "
        "first, the entity's own on top. Fields the site itself determines (tags, antenna "
        "poses, the floor map) are filled in from the site.",
        "",
    ]
    documented = set(models)
    for kind, config in configs.items():
        parts += [model_table(config, f"{kind}: {config.__name__}") + "\n"]
        for model in reachable_models(config)[1:]:  # their nested settings, once each
            if model not in documented:
                documented.add(model)
                parts += [model_table(model) + "\n"]
    return "\n".join(parts).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    text = document()
    if not args or args[0] == "-":
        sys.stdout.write(text)
        return 0
    path = Path(args[0])
    old = path.read_text(encoding="utf-8") if path.exists() else ""
    if old != text:
        path.write_text(text, encoding="utf-8")
    print(f"{path}: {'updated' if old != text else 'up to date'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
