"""Mutate the shipped scenarios and count what becomes of each mutant.

    python docs/mutate_scenarios.py --count 1000           # counts, one line each
    python docs/mutate_scenarios.py --count 1000 --show 5  # and the first 5 of each kind

Each mutant is one shipped scenario (``scenarios/*.toml``, cut to ``duration_s = 1``)
with one change: a key deleted or written twice, a value of the wrong type, or a
number made zero, negative, huge (1e300, a 400-digit integer), tiny (1e-300), NaN,
infinite, or ten times larger or smaller. Each must end one of three ways:

* ``refused``: a :class:`~swarm.scenario.ScenarioError` naming the file and a key (or,
  for TOML that does not parse, the line);
* ``flew``: one simulated second with a finite state throughout;
* ``diverged``: a drone left its flight envelope and the engine said so (the run's
  ``crashes``, or a ``DivergenceError``).

Anything else is a failure: ``traceback`` (any other exception), ``unnamed`` (a
ScenarioError that names no key) or ``silent_nan`` (a non-finite state, unreported).
Deterministic: the same ``--seed`` gives the same mutants. ``tests/test_scenario_ranges.py``
draws its mutants with these functions.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import random
import re
import sys
import time
import tomllib
import traceback
import typing
import warnings
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from swarm.engine import sim
from swarm.scenario import Scenario, ScenarioError, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
FLIGHT_S = 1.0  # how long a mutant that parses flies [s]
NUMERIC_OPS = ("zero", "negative", "huge", "tiny", "nan", "inf", "-inf", "huge_int",
               "times10", "tenth")
OPS = ("delete", "duplicate", "wrong_type", *NUMERIC_OPS)
GOOD = ("refused", "flew", "diverged")
BAD = ("traceback", "unnamed", "silent_nan")
# What the engine may raise for a run that left its envelope (another module owns it).
DIVERGENCE = tuple(e for e in (getattr(sim, "DivergenceError", None),) if e is not None)

Path_ = tuple[str | int, ...]


# ----------------------------------------------------------------------------- TOML out


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)  # nan, inf, -inf and 1e+300 are TOML as Python writes them
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__}")


def _table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dump(data: dict, dup: Path_ | None = None) -> str:
    """``data`` as TOML; the key at ``dup`` (a key of a table) is written twice."""
    lines: list[str] = []
    _dump(data, (), lines, dup)
    return "\n".join(lines).strip() + "\n"


def _dump(d: dict, prefix: Path_, lines: list[str], dup: Path_ | None) -> None:
    name = ".".join(str(p) for p in prefix if isinstance(p, str))
    later = []
    for k, v in d.items():
        if isinstance(v, dict) or _table_array(v):
            later.append((k, v))
            continue
        line = f"{_key(k)} = {_value(v)}"
        lines.extend([line, line] if dup == (*prefix, k) else [line])
    for k, v in later:
        sub = f"{name}.{_key(k)}" if name else _key(k)
        if isinstance(v, dict):
            header = f"[{sub}]"
            lines.extend(["", header, header] if dup == (*prefix, k) else ["", header])
            _dump(v, (*prefix, k), lines, dup)
        else:
            for i, item in enumerate(v):
                lines.extend(["", f"[[{sub}]]"])
                _dump(item, (*prefix, k, i), lines, dup)


# ------------------------------------------------------------------------------ mutants


def targets(d: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every key and array element of parsed TOML ``d``, as paths."""
    out: list[Path_] = []
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        out.extend(targets(v, (*prefix, k)))
    return out


def _get(d: Any, path: Path_) -> Any:
    for p in path:
        d = d[p]
    return d


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _wrong_type(v: Any) -> Any:
    if _is_number(v):
        return "text"
    if isinstance(v, str):
        return 1
    if isinstance(v, bool):
        return "yes"
    return 1.0  # a table or an array becomes a number


def _numeric(op: str, v: int | float) -> int | float:
    return {"zero": 0 * v, "negative": -v if v else -1, "huge": 1e300, "tiny": 1e-300,
            "nan": float("nan"), "inf": float("inf"), "-inf": float("-inf"),
            "huge_int": 10**400, "times10": v * 10, "tenth": v / 10 if v else 0.1}[op]


def key_text(path: Path_) -> str:
    """``drone[2].offset_m[1]`` for the path ``("drone", 2, "offset_m", 1)``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


@dataclass(frozen=True)
class Mutant:
    source: str  # the file name errors should name
    base: str  # the shipped scenario it came from
    op: str  # one of OPS
    key: str  # the key path it changed
    text: str  # the mutated TOML
    folder: Path  # the shipped scenario's (where a relative leader.steering is found)


def base_data(path: Path) -> dict:
    """A shipped scenario, parsed, cut to :data:`FLIGHT_S`."""
    data = tomllib.loads(path.read_text())
    data["duration_s"] = FLIGHT_S
    return data


def mutate(path: Path, op: str, pick: int) -> Mutant:
    """Mutant ``op`` of scenario ``path`` at its ``pick``-th (modulo) possible target."""
    data = base_data(path)
    every = targets(data)
    if op in NUMERIC_OPS:
        every = [t for t in every if _is_number(_get(data, t))]
    elif op == "duplicate":
        every = [t for t in every if isinstance(t[-1], str)]
    target = every[pick % len(every)]
    parent, last = _get(data, target[:-1]), target[-1]
    source = f"mutant-{path.stem}.toml"
    if op == "duplicate":
        return Mutant(source, path.name, op, key_text(target), dump(data, dup=target),
                      path.parent)
    if op == "delete":
        del parent[last]
    elif op == "wrong_type":
        parent[last] = _wrong_type(parent[last])
    else:
        parent[last] = _numeric(op, parent[last])
    return Mutant(source, path.name, op, key_text(target), dump(data), path.parent)


def draw(rng: random.Random) -> Mutant:
    """One mutant: a random scenario, operation and target."""
    return mutate(rng.choice(SCENARIOS), rng.choice(OPS), rng.randrange(10**6))


# ------------------------------------------------------------------------------ verdict


def names_a_key(message: str, source: str) -> bool:
    """Whether ``message`` reads ``SOURCE: KEY.PATH: ...`` with a real key path (or
    ``SOURCE: not valid TOML: ... 'the line'``)."""
    if not message.startswith(f"{source}: "):
        return False
    rest = message[len(source) + 2:]
    if rest.startswith("not valid TOML: "):
        return True  # the parser names the line; on a duplicate key, the key's line
    return is_key_path(rest.split(": ", 1)[0])


def is_key_path(text: str) -> bool:
    """Whether ``text`` (``drone[2].offset_m[1]``) is a key path of a scenario file."""
    cls: Any = Scenario
    parts = text.split(".")
    for n, part in enumerate(parts):
        m = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)", part)
        if m is None or cls is None:
            return False
        fields = {f.metadata.get("toml", f.name): f for f in dataclasses.fields(cls)}
        if m.group(1) not in fields:
            return False
        tp = typing.get_type_hints(cls)[fields[m.group(1)].name]
        cls = _table_class(tp)
        if n < len(parts) - 1 and cls is None:
            return False
    return True


def _table_class(tp: Any) -> type | None:
    args = [a for a in typing.get_args(tp) if a is not type(None)] or [tp]
    for a in (tp, *args):
        if dataclasses.is_dataclass(a):
            return a  # type: ignore[return-value]
        inner = typing.get_args(a)
        if typing.get_origin(a) is tuple and inner and dataclasses.is_dataclass(inner[0]):
            return inner[0]
    return None


@dataclass(frozen=True)
class Verdict:
    kind: str  # one of GOOD or BAD
    detail: str  # the error message, the crash line, or the traceback


def judge(m: Mutant) -> Verdict:
    """Parse the mutant; if it parses, fly it for :data:`FLIGHT_S`."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            s = parse_scenario(m.text, m.source, m.folder)
    except ScenarioError as exc:
        kind = "refused" if names_a_key(str(exc), m.source) else "unnamed"
        return Verdict(kind, str(exc))
    except Exception:
        return Verdict("traceback", traceback.format_exc())
    try:
        flight = s if s.duration_s <= FLIGHT_S else replace(s, duration_s=FLIGHT_S)
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            result = sim.simulate(flight)
    except DIVERGENCE as exc:
        return Verdict("diverged", str(exc))
    except Exception:
        return Verdict("traceback", traceback.format_exc())
    if getattr(result, "crashes", None):
        return Verdict("diverged", result.crash_line() or str(result.crashes[0]))
    if not np.isfinite(result.logs.state).all():
        return Verdict("silent_nan", "a non-finite state that nothing reported")
    return Verdict("flew", "")


def run(count: int, seed: int = 0) -> tuple[Counter, dict[str, list[tuple[Mutant, Verdict]]]]:
    """``count`` mutants from ``seed``: the verdicts' counts and the mutants of each."""
    rng = random.Random(seed)
    counts: Counter = Counter()
    seen: dict[str, list[tuple[Mutant, Verdict]]] = {}
    for _ in range(count):
        m = draw(rng)
        v = judge(m)
        counts[v.kind] += 1
        if v.kind == "refused":
            # Did the message name the very key changed, or another one (a rule across keys)?
            counts["refused: the mutated key" if _names(v.detail, m) else
                   "refused: another key or the line"] += 1
        seen.setdefault(v.kind, []).append((m, v))
    return counts, seen


def _names(message: str, m: Mutant) -> bool:
    named = message[len(m.source) + 2:].split(": ", 1)[0]
    return named.startswith(m.key) or m.key.startswith(named)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=1000, help="how many mutants")
    p.add_argument("--seed", type=int, default=0, help="which mutants")
    p.add_argument("--show", type=int, default=0, metavar="N",
                   help="print the first N mutants of each outcome")
    args = p.parse_args()
    t0 = time.perf_counter()
    counts, seen = run(args.count, args.seed)
    for kind in (*GOOD, *BAD):
        print(f"{kind:>10}: {counts[kind]}")
    for extra in sorted(k for k in counts if ":" in k):
        print(f"  {extra}: {counts[extra]}")
    print(f"{args.count} mutants in {time.perf_counter() - t0:.1f} s (seed {args.seed})")
    for kind, items in seen.items():
        for m, v in items[: args.show if kind in GOOD else max(args.show, 3)]:
            print(f"\n[{kind}] {m.base} {m.op} {m.key}:\n  {v.detail.strip()[-1500:]}")
    return 1 if any(counts[k] for k in BAD) else 0


if __name__ == "__main__":
    sys.exit(main())
