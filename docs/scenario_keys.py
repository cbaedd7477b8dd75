"""docs/scenarios.md, generated from the scenario dataclasses.

    python docs/scenario_keys.py           # print the document (Markdown)
    python docs/scenario_keys.py --write   # write docs/scenarios.md

Every key of a scenario file, by its full TOML path, with its type, unit, default, range
and meaning. All of it comes from the dataclasses: a field declared with
:func:`swarm.ranges.spec` carries its unit, range and meaning as metadata (what the loader
and ``swarm check`` enforce); for a field without it the meaning is its source comment.
``tests/test_scenario_ranges.py`` fails when docs/scenarios.md is not what this prints.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import types
import typing
from pathlib import Path
from typing import Any

from swarm import scenario as scn
from swarm.ranges import DOC, RANGE, UNIT, choices_of, fmt, range_text

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "scenarios.md"
COLUMNS = ("Key", "Type", "Unit", "Default", "Range", "Meaning")


@dataclasses.dataclass
class Table:
    """One TOML table (``[vehicle]``, ``[[wind.gusts]]``) and its keys' rows."""

    header: str
    cls: type
    rows: list[tuple[str, ...]] = dataclasses.field(default_factory=list)


def _optional(tp: Any) -> tuple[Any, bool]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0], True
    return tp, False


def _type_text(tp: Any) -> str:
    tp, optional = _optional(tp)
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            text = f"[{_type_text(args[0])}, ...]"
        else:
            text = "[" + ", ".join(_type_text(a) for a in args) + "]"
    else:
        text = ("string" if typing.get_origin(tp) is typing.Literal else
                {float: "float", int: "int", str: "string", bool: "bool"}.get(tp, str(tp)))
    return f"{text}, optional" if optional else text


def _value_text(v: Any) -> str:
    if v is None:
        return "unset"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return fmt(v)
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_value_text(x) for x in v) + "]"
    return str(v)


def _comment(cls: type, name: str) -> tuple[str, str]:
    """``(trailing, above)``: the comment on ``name``'s line in ``cls``'s source and the
    comment lines just above it ('' where there is none)."""
    pattern = re.compile(rf"^\s+{re.escape(name)}\s*:.*?(?:#\s*(.+))?$")
    lines = inspect.getsource(cls).splitlines()
    for i, line in enumerate(lines):
        m = pattern.match(line)
        if m:
            above: list[str] = []
            for prev in reversed(lines[:i]):
                if not prev.strip().startswith("#"):
                    break
                above.insert(0, prev.strip().lstrip("#").strip())
            return (m.group(1) or "").strip(), " ".join(above)
    return "", ""


def _inner_dataclass(tp: Any) -> tuple[type | None, bool]:
    """``(cls, is_array)`` for a table (``Vehicle``) or array-of-tables field."""
    tp, _ = _optional(tp)
    if dataclasses.is_dataclass(tp):
        return tp, False
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis and dataclasses.is_dataclass(args[0]):
            return args[0], True
    return None, False


def _walk(cls: type, prefix: str, header: str, instance: Any, tables: list[Table]) -> None:
    table = Table(header, cls)
    tables.append(table)
    hints = typing.get_type_hints(cls)
    nested = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("tables"):  # tables named by a registered kind (not a key)
            continue
        key = f.metadata.get("toml", f.name)
        path = f"{prefix}{key}"
        inner, is_array = _inner_dataclass(hints[f.name])
        if inner is not None:
            if is_array:
                nested.append((inner, f"{path}[].", f"[[{path}]]", None))
            else:
                default = (getattr(instance, f.name) if instance is not None
                           else f.default_factory())  # type: ignore[misc]
                nested.append((inner, f"{path}.", f"[{path}]", default))
            continue
        has_default = not (f.default is dataclasses.MISSING
                           and f.default_factory is dataclasses.MISSING)
        if instance is not None:
            default = _value_text(getattr(instance, f.name))
            if not has_default:
                default += " (required in the table)"
        elif has_default:
            value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            default = _value_text(value)
        else:
            default = "required"
        comment, above = _comment(cls, f.name)
        unit = f.metadata.get(UNIT)
        if unit is None:  # no metadata: the comment's "[unit]", if any
            m = re.search(r"\[([^\]]+)\]\s*$", comment)
            unit = m.group(1) if m else ""
            comment = comment[:m.start()].strip() if m else comment
        if RANGE in f.metadata:
            rng = range_text(*f.metadata[RANGE], "")
        elif f.name in choices_of(cls):
            rng = " | ".join(f'"{c}"' for c in choices_of(cls)[f.name])
        else:
            rng = "—"
        doc = f.metadata.get(DOC) or comment or above
        table.rows.append((f"`{path}`", _type_text(hints[f.name]), unit, default, rng, doc))
    for inner, sub_prefix, sub_header, default in nested:
        _walk(inner, sub_prefix, sub_header, default, tables)


def tables() -> list[Table]:
    """Every table of a scenario file, the top level first, in field order."""
    out: list[Table] = []
    _walk(scn.Scenario, "", "top level", None, out)
    return out


def _summary(cls: type) -> str:
    """The first paragraph of ``cls``'s docstring, on one line."""
    return " ".join((inspect.getdoc(cls) or "").split("\n\n")[0].split())


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render() -> str:
    """The whole of docs/scenarios.md."""
    lines = [
        "# Scenario keys",
        "",
        "<!-- Generated by `python docs/scenario_keys.py --write` from the dataclasses; "
        "do not edit. -->",
        "",
        "Every key a scenario file (`scenarios/*.toml`) may hold, by its full TOML path "
        "(`drone[]` is each `[[drone]]` table). A key left out takes its default. Ranges "
        "are closed, `[lo, hi]`, and hold for every number of an array; a value outside "
        "is refused with the file, the key and the range:",
        "",
        "```",
        "$ swarm check bad.toml",
        "swarm: bad.toml: vehicle.arm_m: 1e9 is outside [0.01, 5] m",
        "```",
        "",
        "`swarm check SCENARIO` validates a file without flying it and prints it with "
        "every default explicit. A key whose range is `—` has none yet (its table's "
        "dataclass does not declare one).",
        "",
        "Rules across keys:",
        "",
        "- `log_hz`, `comm_hz` and, where the wind blows, `wind.sample_hz` divide the "
        "step rate `1/dt_s` (so none is faster), and `duration_s` is a whole number of "
        "steps.",
        "- `duration_s` is at least one log period and one communication period.",
        f"- Steps times drones is at most {fmt(scn.MAX_DRONE_STEPS)}, and logged samples "
        f"times drones at most {fmt(scn.MAX_LOGGED_SAMPLES)}.",
        "- Drone ids are unique; `formation.leader`, `formation.successor`, "
        "`formation.pinned` and `formation.edges` name drone ids, and every follower "
        "reaches the leader through the edges (or is pinned).",
        "- `disturbance.drones` and `plant.drones` name drone ids, each once.",
        "- A detour goes out and comes back within its duration: `2 ramp_s <= duration_s`.",
        "- `vehicle.rotor_speed_max_rad_s` lifts the vehicle (4 b w_max^2 > m g).",
        "",
    ]
    for table in tables():
        title = table.header if table.header == "top level" else f"`{table.header}`"
        lines += [f"## {title}", "", _summary(table.cls), ""]
        if not table.rows:  # (a table that only holds tables, such as [leader])
            lines += ["No keys of its own: its tables follow.", ""]
            continue
        lines += ["| " + " | ".join(COLUMNS) + " |",
                  "|" + "|".join("---" for _ in COLUMNS) + "|"]
        lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in table.rows]
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true", help=f"write {OUT.relative_to(ROOT)}")
    args = p.parse_args()
    text = render()
    if args.write:
        OUT.write_text(text)
        print(f"wrote {OUT}")
    else:
        print(text, end="")


if __name__ == "__main__":
    main()
