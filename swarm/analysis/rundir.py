"""Run directories: what every run leaves on disk, and how to read it back.

Layout of ``runs/<time>-<scenario>/`` (documented on the site's getting-started page)::

    scenario.toml     the scenario as run, every value explicit
    manifest.json     seed, controller, drone ids, leader, edges, versions, command, host
    trajectory.npz    t (T,), the logged arrays of :class:`swarm.engine.logs.Logs` (T, N, ...),
                      alive (T, N), drone_ids (N,), leader_id (T,) the formation's
                      leader at each sample (-1: none, every drone holding)
    metrics.json      the run's metrics
    events.jsonl      one JSON object per line: t, wall, kind, drone_id, detail
    plots/*.png       report plots
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import platform
import socket
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from swarm.engine import logs
from swarm.scenario import Scenario, scenario_to_toml

ARRAYS = ("t", *logs.NAMES, "alive", "drone_ids", "leader_id")  # trajectory.npz


def default_run_dir(scenario_name: str, root: str | Path = "runs", tag: str = "") -> Path:
    """``runs/<YYYYmmdd-HHMMSS>-<scenario>[-tag]``, made unique if it exists."""
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{stamp}-{scenario_name}{'-' + tag if tag else ''}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = Path(f"{base}-{k}")
    return path


def versions() -> dict[str, str]:
    """Versions of this package and the libraries that shape its numbers."""
    out = {"python": platform.python_version()}
    for name in ("ladrc-swarm", "numpy", "scipy", "numba", "eclipse-zenoh", "viser",
                 "pettingzoo", "matplotlib"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def manifest(scenario: Scenario, controller: str, engine: str, edges: list[list[int]],
             **extra: object) -> dict:
    """The manifest of a run: enough to say exactly what ran, where and how."""
    return {
        "scenario": scenario.name,
        "controller": controller,
        "engine": engine,
        "seed": scenario.seed,
        "drone_ids": list(scenario.drone_ids),
        "leader": scenario.formation.leader,
        "edges": edges,
        "dt_s": scenario.dt_s,
        "log_hz": scenario.log_hz,
        "comm_hz": scenario.comm_hz,
        "disturbance_reading": scenario.disturbance.reading
        if scenario.disturbance.enabled else None,
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "time": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "versions": versions(),
        **extra,
    }


class EventLog:
    """Append-only ``events.jsonl``, flushed per event so a crash keeps what was said."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._f = path.open("a", encoding="utf-8")
        self.events: list[dict] = []

    def add(self, kind: str, t: float | None = None, drone_id: int | None = None,
            detail: str = "", **extra: object) -> dict:
        ev = {"t": t, "wall": time.time(), "kind": kind, "drone_id": drone_id,
              "detail": detail, **extra}
        self._f.write(dumps(ev, indent=None) + "\n")
        self._f.flush()
        self.events.append(ev)
        return ev

    def close(self) -> None:
        self._f.close()


def write_trajectory(path: Path, **arrays: np.ndarray) -> None:
    """Write ``trajectory.npz`` atomically (a temp file then a rename)."""
    missing = [k for k in ARRAYS if k not in arrays]
    if missing:
        raise ValueError(f"trajectory arrays missing: {missing}")
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
    tmp.replace(path)


def write_json(path: Path, obj: object) -> None:
    write_text(path, dumps(obj) + "\n")


def write_text(path: Path, text: str) -> None:
    """Write a file whole or not at all: a process polling for it never reads it empty or
    half written (``Path.write_text`` truncates first, then writes)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def dumps(obj: object, indent: int | None = 2) -> str:
    """Strict JSON (RFC 8259): numpy values as plain numbers, and a non-finite float
    (NaN, infinity: "no value") as ``null``, never as ``NaN`` or ``Infinity``."""
    return json.dumps(_strict(obj), indent=indent, allow_nan=False)


def _strict(o: object) -> object:
    if isinstance(o, dict):
        return {k: _strict(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_strict(v) for v in o]
    if isinstance(o, np.ndarray):
        return _strict(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if o is None or isinstance(o, str | int | float | bool):
        return o
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_scenario(path: Path, scenario: Scenario) -> None:
    path.write_text(scenario_to_toml(scenario))


def flown_scenario(path: str | Path) -> Scenario:
    """The scenario a run directory's drones flew: its ``scenario.toml`` with the actions
    of its ``events.jsonl`` folded in (:func:`swarm.actions.amend`: a cockpit session's
    losses, gusts and shapes)."""
    from swarm import actions
    from swarm.scenario import load_scenario

    path = Path(path)
    s = load_scenario(path / "scenario.toml")
    ev = path / "events.jsonl"
    return actions.amend(s, actions.read(ev, s)) if ev.exists() else s


@dataclass
class RunData:
    """A run directory read back."""

    path: Path
    manifest: dict
    metrics: dict
    events: list[dict]
    arrays: dict[str, np.ndarray]


def read_run(path: str | Path) -> RunData:
    """Read a run directory (the web view's replay and the tests use this)."""
    path = Path(path)
    if not (path / "trajectory.npz").exists():
        raise FileNotFoundError(f"{path}: not a run directory (no trajectory.npz)")
    with np.load(path / "trajectory.npz") as z:
        arrays = {k: z[k] for k in z.files}
    man = json.loads((path / "manifest.json").read_text())
    met_path = path / "metrics.json"
    met = json.loads(met_path.read_text()) if met_path.exists() else {}
    return RunData(path, man, met, read_events(path / "events.jsonl"), arrays)


LEADER_EVENTS = ("leader_change", "hold")
"""The events a drone writes when the formation's leader changes: a successor takes over
(``drone_id`` the new leader), or every drone holds (no leader)."""


def leader_column(scenario: Scenario, t: np.ndarray, events: list[dict]) -> np.ndarray:
    """The formation's leader at each logged sample ``t (T,)`` [s], a drone index in the
    scenario's order (-1: none, the formation holds): the scenario's leader, then each
    change the drones recorded (:data:`LEADER_EVENTS`) from the sample at its time on.
    Every drone records the changes it applies; each change counts once, at the
    earliest time any drone applied it."""
    ids = list(scenario.drone_ids)
    first: dict[tuple, dict] = {}
    for ev in events:  # (a malformed line, or one with no simulated time, says nothing)
        if isinstance(ev, dict) and ev.get("kind") in LEADER_EVENTS and ev.get("t") is not None:
            key = (ev["kind"], ev.get("drone_id"), ev.get("replaces"))
            if key not in first or ev["t"] < first[key]["t"]:
                first[key] = ev
    lead = np.full(len(t), scenario.leader_index, dtype=np.int64)
    for ev in sorted(first.values(), key=lambda e: e["t"]):
        new = ids.index(ev["drone_id"]) if ev["kind"] == "leader_change" else -1
        lead[np.searchsorted(t, ev["t"] - 1e-9):] = new
    return lead


def losses_of(scenario: Scenario, events: list[dict]) -> list[tuple[int, int]]:
    """The drones lost during a run, ``(tick, index)`` in tick order, from its events:
    each at the earliest simulated time any drone (or the launcher) saw it lost."""
    ids = list(scenario.drone_ids)
    first: dict[int, float] = {}
    for ev in events:
        if (isinstance(ev, dict) and ev.get("kind") == "drone_lost"
                and ev.get("t") is not None and ev.get("drone_id") in ids):
            i = ids.index(ev["drone_id"])
            first[i] = min(first.get(i, np.inf), float(ev["t"]))
    return sorted(((round(t / scenario.dt_s), i) for i, t in first.items()),
                  key=lambda e: e[0])


def leaders_of(run: RunData, scenario: Scenario) -> np.ndarray:
    """The leader column ``(T,)`` of a run read back, as drone indices in ``scenario``'s
    order (-1: none). A run written before runs recorded it: from its events."""
    if "leader_id" not in run.arrays:
        return leader_column(scenario, run.arrays["t"], run.events)
    ids = list(scenario.drone_ids)
    return np.array([ids.index(int(i)) if i >= 0 else -1 for i in run.arrays["leader_id"]],
                    dtype=np.int64)


def read_events(path: Path) -> list[dict]:
    """The events of an ``events.jsonl`` (none if there is no file)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
