"""pydantic's validation errors of a scenario file turned into :class:`Issue` s that
name the field path and say what was expected."""

from __future__ import annotations

import difflib
import json
import re
from typing import get_args, get_origin

from pydantic import BaseModel

from flexsync.files.errors import Issue, format_path, show_value
from flexsync.files.schema import (
    ARM_AGENT_FIELDS,
    CHANNEL_KINDS,
    CONTROLLER_TYPES,
    DISTRIBUTIONS,
    PRESETS,
    ROBOT_KINDS,
    ROBOT_TYPES,
    TAGGED,
    TAGS,
    ScenarioSpec,
)


def issue_from_pydantic(err: dict) -> Issue:
    raw = tuple(err["loc"])
    kind = err["type"]
    loc = [p for p in raw if p not in TAGS]
    if kind == "extra_forbidden":  # the last entry is the user's key, even if it looks like a tag
        loc = [p for p in raw[:-1] if p not in TAGS] + [raw[-1]]
    value = err.get("input")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        known = _keys_at(raw[:-1])
        key = str(loc[-1])
        message = f"unknown key {key!r}"
        close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
        if close:
            message += f"; did you mean {close[0]!r}?"
        if known:
            message += f" (allowed here: {', '.join(known)})"
        if len(loc) > 2 and loc[:2] in (["robots", "plant"], ["robots", "model"]):
            others = [
                k
                for k, other in ROBOT_KINDS.items()
                if f"<robots:{k}>" not in raw and key in other.fields
            ]
            if others:
                message += f"; {key!r} is a parameter of robots.type = {json.dumps(others[0])}"
        if len(loc) > 1 and key in ScenarioSpec.model_fields:
            message += (
                f"; {key!r} is a top-level key: in TOML it must come before the first "
                "[table] header, or every key after a header belongs to that table"
            )
        return Issue(format_path(loc), message)
    if kind == "missing":
        return Issue(format_path(loc), "required, but missing")
    tag = raw[-1] if raw and raw[-1] in TAGS else None
    got = f", got {show_value(value)}"
    if kind in ("float_type", "float_parsing"):
        if "<robots:arm>" in raw and any(p in ARM_AGENT_FIELDS for p in loc[-2:]):
            what = "a number, or a list with one number per arm (this is per arm, not per link)"
        elif tag == "<number>" and len(raw) >= 2 and raw[-2] not in ("value", "delays"):
            what = "a number, a list with one number per agent, or a list of per-joint lists"
        else:
            what = "a number"
        message = f"expected {what}{got}"
    elif kind == "finite_number":
        message = f"expected a finite number{got}"
    elif kind in ("int_type", "int_parsing", "int_from_float"):
        message = f"expected an integer{got}"
    elif kind == "bool_type":
        message = f"expected true or false{got}"
    elif kind == "string_type":
        message = f"expected a string{got}"
    elif kind == "list_type":
        message = f"expected a list{got}"
    elif kind in ("model_type", "model_attributes_type", "dict_type"):
        message = f"expected a table{got}"
    elif kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {
            "greater_than": ">",
            "greater_than_equal": ">=",
            "less_than": "<",
            "less_than_equal": "<=",
        }[kind]
        bound = next(iter(ctx.values()))
        if isinstance(bound, int):
            message = f"expected an integer {op} {bound}{got}"
        else:
            message = f"expected a number {op} {bound:g}{got}"
    elif kind in ("too_short", "too_long"):
        lo = ctx.get("min_length")
        n = ctx.get("actual_length")
        message = f"expected {'at least' if kind == 'too_short' else 'at most'} "
        if kind == "too_short":
            message += f"{lo} item{'s' if lo != 1 else ''}, got {n}"
        else:
            message += f"{ctx.get('max_length')} items, got {n}"
        if len(loc) >= 2 and loc[-2] == "edges":
            message += " (an edge is [sender, receiver])"
        if len(loc) >= 2 and loc[-2] == "per_edge":
            message += " (a channel is [sender, receiver, delay])"
    elif kind == "literal_error":
        expected = str(ctx.get("expected", ""))
        options = re.findall(r"'([^']*)'", expected)
        expected = re.sub(r"'([^']*)'", lambda m: json.dumps(m.group(1)), expected)
        message = f"expected {expected}{got}"
        if isinstance(value, str):
            close = difflib.get_close_matches(value, options, n=1, cutoff=0.6)
            if close:
                message += f"; did you mean {json.dumps(close[0])}?"
        if loc == ["robots", "preset"] and isinstance(value, str) and value in PRESETS:
            owner = json.dumps(PRESETS[value].kind)
            message += f"; {json.dumps(value)} is a preset of robots.type = {owner}"
    elif kind == "union_tag_invalid":
        tag_value = str(ctx.get("tag", "")).strip("<>")
        what, key, names = "distribution", "distribution", list(DISTRIBUTIONS)
        for prefix, label, field_key, options in (
            ("controller:", "controller type", "type", CONTROLLER_TYPES),
            ("robots:", "robot type", "type", ROBOT_TYPES),
            ("channels:", "channel kind", "kind", CHANNEL_KINDS),
        ):
            if tag_value.startswith(prefix):
                tag_value = tag_value.removeprefix(prefix)
                what, key, names = label, field_key, list(options)
        message = f"unknown {what} {json.dumps(tag_value)}; expected one of " + ", ".join(
            json.dumps(n) for n in names
        )
        close = difflib.get_close_matches(tag_value, names, n=1, cutoff=0.6)
        if close:
            message += f"; did you mean {json.dumps(close[0])}?"
        loc = loc + [key]
    elif kind == "union_tag_not_found" and loc and loc[-1] == "channels":
        names = ", ".join(json.dumps(n) for n in CHANNEL_KINDS)
        if isinstance(value, dict):
            message = f"the channels table needs the key 'kind' (one of {names})"
            if "kind" in value:
                message += f", got {show_value(value['kind'])}"
                loc = loc + ["kind"]
        else:
            message = f"expected a table with the key 'kind' (one of {names}){got}"
    elif kind == "union_tag_not_found":
        names = ", ".join(json.dumps(n) for n in DISTRIBUTIONS)
        if isinstance(value, dict):
            message = f"a distribution table needs the key 'distribution' (one of {names})"
            if "distribution" in value:
                message += f", got {show_value(value['distribution'])}"
        else:
            message = f"expected a table with the key 'distribution' (one of {names}){got}"
    elif kind == "value_error":
        message = str(err.get("msg", "")).removeprefix("Value error, ")
    else:
        message = f"{err.get('msg', kind)}{got}"
    return Issue(format_path(loc), message)


def _keys_at(loc: tuple) -> list[str]:
    """Field names of the model at ``loc`` (with union tags), for "did you mean"."""
    cls: type[BaseModel] | None = ScenarioSpec
    for part in loc:
        if part in TAGGED:
            cls = TAGGED[part]
        elif isinstance(part, int) or part in TAGS:
            continue
        elif cls is not None and part in cls.model_fields:
            models = models_in(cls.model_fields[part].annotation)
            cls = models[0] if len(models) == 1 else None
        else:
            return []
    return list(cls.model_fields) if cls is not None else []


def models_in(annotation) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    out: list[type[BaseModel]] = []
    for arg in get_args(annotation) if get_origin(annotation) is not None else ():
        for m in models_in(arg):
            if m not in out:
                out.append(m)
    return out
