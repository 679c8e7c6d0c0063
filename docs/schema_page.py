"""The scenario-file reference, written from the JSON Schema of scenario files, so
that it can never drift from what ``flexsync validate`` accepts."""

from __future__ import annotations

import json
from pathlib import Path

from flexsync.files import json_schema

PAGE = "reference/scenario-schema.md"


def _type(node: dict, defs: dict) -> str:
    if "$ref" in node:
        return f"[{_name(node['$ref'])}](#{_anchor(_name(node['$ref']))})"
    if "anyOf" in node or "oneOf" in node:
        return " or ".join(_type(n, defs) for n in node.get("anyOf", node.get("oneOf")))
    if "const" in node:
        return f"`{json.dumps(node['const'])}`"
    if "enum" in node:
        return " \\| ".join(f"`{json.dumps(v)}`" for v in node["enum"])
    kind = node.get("type", "any")
    if kind == "array":
        return f"list of {_type(node.get('items', {}), defs)}"
    return str(kind)


def _name(ref: str) -> str:
    return ref.rsplit("/", 1)[-1]


def _anchor(name: str) -> str:
    return name.lower()


def _bounds(node: dict) -> str:
    rules = {
        "minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=", "exclusiveMaximum": "<",
        "minItems": "items >=", "maxItems": "items <=",
    }  # fmt: skip
    return ", ".join(f"{op} {node[k]}" for k, op in rules.items() if k in node)


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _table(model: dict, defs: dict) -> list[str]:
    lines = ["| field | type | default | meaning |", "|---|---|---|---|"]
    required = set(model.get("required", ()))
    for key, node in model.get("properties", {}).items():
        default = "required" if key in required else f"`{json.dumps(node.get('default'))}`"
        kind = _type(node, defs)
        bounds = _bounds(node)
        if bounds:
            kind += f" ({bounds})"
        lines.append(
            f"| `{key}` | {_cell(kind)} | {_cell(default)} | {_cell(node.get('description', ''))} |"
        )
    return lines


def render() -> str:
    """The page's Markdown."""
    schema = json_schema()
    defs = schema.get("$defs", {})
    out = [
        "# Scenario file reference",
        "",
        "Generated from the JSON Schema of scenario files (`flexsync schema`) when the",
        "documentation is built; [the guide](../scenario-files.md) explains the format",
        "with examples. Beyond what the schema says, a file is *resolved* (per-agent sizes",
        "reconciled, random parts drawn, flexsync's constructors called), and those checks",
        "name the field too.",
        "",
        f"## {schema.get('title', 'scenario')}",
        "",
        *_table(schema, defs),
    ]
    for name in sorted(defs):
        model = defs[name]
        out += ["", f"## {name}", ""]
        if model.get("description"):
            out += [" ".join(model["description"].split()), ""]
        if "properties" in model:
            out += _table(model, defs)
        else:
            out.append(f"{_cell(_type(model, defs))}")
    return "\n".join(out) + "\n"


def write_schema_page(srcdir: Path) -> Path:
    """Write :data:`PAGE` under ``srcdir`` when its text changed; returns its path."""
    path = srcdir / PAGE
    path.parent.mkdir(exist_ok=True)
    text = render()
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return path
