"""Replays: a run directory, or the runs of a compare run directory, answering for any
simulation time (the view owns the playback clock, :mod:`web.clock`).

A run directory is read by :func:`swarm.analysis.rundir.read_run`, the one reader of the layout
(manifest, metrics, events, the arrays of ``trajectory.npz``); this module checks what
the view needs of it (the arrays' shapes) and turns every way a directory can be
malformed into :class:`RunFormatError`, naming the file and what is wrong. The run's
``scenario.toml`` (:func:`swarm.scenario.load_scenario`) gives the formation error
(:func:`swarm.analysis.report.formation_errors`) and, when the manifest names no edges, the
formation graph to draw (:func:`swarm.analysis.report.graph_edges`, pinning included).
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis import report as swarm_report
from swarm.analysis.compare import CONTROLLERS
from swarm.analysis.metrics import error_norm
from swarm.analysis.rundir import RunData, leaders_of, losses_of, read_run
from swarm.engine.logs import WIDTHS
from swarm.scenario import Scenario, load_scenario
from web.geometry import default_edges, drawn_edges
from web.model import Event, Frame, History, SourceStats, WindField, follower_rms, swarm_rms

__all__ = [
    "COMPARE_CONTROLLERS",
    "CompareSource",
    "ReplaySource",
    "RunFormatError",
    "events_from_rows",
    "is_compare_dir",
    "load_source",
    "read_run_dir",
]

COMPARE_CONTROLLERS: tuple[str, ...] = tuple(CONTROLLERS)
"""The sub-directories a compare run directory may hold, in display order."""


class RunFormatError(ValueError):
    """A run directory whose files do not have the documented layout."""


def read_run_dir(run_dir: str | Path) -> RunData:
    """:func:`swarm.analysis.rundir.read_run`, with every failure as a :class:`RunFormatError`
    that names the file (and the line of ``events.jsonl``) and what is wrong."""
    path = Path(run_dir)
    for name in ("trajectory.npz", "manifest.json"):
        if not (path / name).exists():
            raise RunFormatError(f"{path}: no {name}")
    try:
        run = read_run(path)
    except json.JSONDecodeError as exc:
        raise RunFormatError(f"{_json_culprit(path, exc)}: not JSON ({exc})") from None
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise RunFormatError(f"{path / 'trajectory.npz'}: unreadable ({exc})") from None
    if not isinstance(run.manifest, dict):
        raise RunFormatError(f"{path / 'manifest.json'}: expected a JSON object")
    return run


def _json_culprit(path: Path, exc: json.JSONDecodeError) -> str:
    """Which file of a run directory held the text ``read_run`` failed to parse."""
    for name in ("manifest.json", "metrics.json"):
        if (path / name).exists() and (path / name).read_text() == exc.doc:
            return str(path / name)
    events = path / "events.jsonl"
    if events.exists():
        for k, line in enumerate(events.read_text().splitlines(), 1):
            if line == exc.doc:
                return f"{events}: line {k}"
    return str(path)


def events_from_rows(rows: list[Any]) -> list[Event]:
    """Events from the rows of ``events.jsonl`` (:func:`swarm.analysis.rundir.read_events`), sorted
    by time. A row that is not an object with a ``kind`` is skipped; a null ``t`` is
    estimated from ``wall``, relative to the first row that has both (else the start)."""
    parsed = []
    for obj in rows:
        try:
            drone = obj.get("drone_id")
            detail = str(obj.get("detail") or "")
            if obj["kind"] == "action":  # (what it was leads: "lose: drone 2 lost ...")
                detail = f"{obj.get('action')}: {detail}"
            parsed.append((
                None if obj.get("t") is None else float(obj["t"]), str(obj["kind"]),
                None if drone is None else int(drone), detail,
                None if obj.get("wall") is None else float(obj["wall"]),
            ))
        except (ValueError, KeyError, TypeError, AttributeError):
            continue
    anchor = next(((t, w) for t, _, _, _, w in parsed if t is not None and w is not None),
                  None)
    events = []
    for t, kind, drone, detail, wall in parsed:
        if t is None:
            t = anchor[0] + wall - anchor[1] if anchor and wall is not None else 0.0
        events.append(Event(t=t, kind=kind, drone_id=drone, detail=detail, wall=wall))
    events.sort(key=lambda e: e.t)
    return events


def _array(run: RunData, key: str, shape: tuple[int | None, ...],
           default: np.ndarray | None = None) -> np.ndarray:
    """``run.arrays[key]`` checked against ``shape`` (None: any length); ``default`` if
    absent (None: required)."""
    where = run.path / "trajectory.npz"
    if key not in run.arrays:
        if default is None:
            raise RunFormatError(f"{where}: missing array {key!r}")
        return default
    arr = np.asarray(run.arrays[key])
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in
                                        zip(shape, arr.shape, strict=True))
    if not ok:
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise RunFormatError(f"{where}: {key}: expected shape {want}, got {arr.shape}")
    return arr


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


class ReplaySource:
    """A recorded run, answering for any simulation time.

    States, references, rotor speeds, winds and formation errors are interpolated
    linearly between logged samples (angles along the short way round); ``alive`` is held
    from the previous sample and also cleared by ``drone_lost`` events. The formation
    error is computed once, with :func:`swarm.analysis.report.formation_errors`, from the run's
    ``scenario.toml`` (without one it is unknown: see :attr:`formation_note`).

    Args:
        run_dir: a run directory (``trajectory.npz`` and ``manifest.json``; optional
            ``events.jsonl``, ``metrics.json`` and ``scenario.toml``).
        wind_field: the true wind field, if the caller can rebuild it (optional).
        scenario: the run's scenario (None: read ``scenario.toml`` when there is one).

    Raises:
        RunFormatError: a missing file, a file that is not JSON, or an array of the
            wrong shape (names the file and the key).
    """

    live = False

    def __init__(self, run_dir: str | Path, wind_field: WindField | None = None,
                 scenario: Scenario | None = None) -> None:
        self.run_dir = Path(run_dir)
        run = read_run_dir(self.run_dir)
        self.t = _array(run, "t", (None,)).astype(np.float64)
        big_t = self.t.shape[0]
        self.state = _array(run, "state", (big_t, None, WIDTHS["state"])).astype(np.float64)
        n = self.state.shape[1]
        self._ids = _array(run, "drone_ids", (n,)).astype(np.int64)
        self.reference = _array(run, "reference", (big_t, n, WIDTHS["reference"])
                                ).astype(np.float64)
        self._has_wind = "wind" in run.arrays
        rotors, winds = (big_t, n, WIDTHS["rotor_speed"]), (big_t, n, WIDTHS["wind"])
        self.rotor_speed = _array(run, "rotor_speed", rotors, np.zeros(rotors)).astype(float)
        self.wind = _array(run, "wind", winds, np.zeros(winds)).astype(float)
        self.alive = _array(run, "alive", (big_t, n), np.ones((big_t, n), bool)).astype(bool)
        where = run.path / "trajectory.npz"
        if big_t == 0:
            raise RunFormatError(f"{where}: t: no samples")
        if np.any(np.diff(self.t) <= 0):
            raise RunFormatError(f"{where}: t: not strictly increasing")
        self.manifest: dict[str, Any] = run.manifest
        self.controller = str(run.manifest.get("controller")
                              or (run.metrics or {}).get("controller") or "unknown")
        self.name = str(run.manifest.get("scenario", self.run_dir.name))
        self._events = events_from_rows(run.events)
        self._wind_field = wind_field
        # Deaths announced by events (and never revived) clear `alive` from then on.
        for ev in self._events:
            if ev.kind == "drone_lost" and ev.drone_id in self._ids:
                col = int(np.flatnonzero(self._ids == ev.drone_id)[0])
                self.alive[self.t >= ev.t - 1e-9, col] = False
        self.tracking = error_norm(self.state[:, :, 0:3], self.reference)
        self.tracking_rms = swarm_rms(self.tracking, self.alive)
        self.scenario, self._formation_note = self._scenario(scenario)
        self.formation = np.full((big_t, n), np.nan)
        self.formation_rms = np.full(big_t, np.nan)
        if self.scenario is not None:
            self._formation_errors(self.scenario, leaders_of(run, self.scenario),
                                   losses_of(self.scenario, run.events))
        leader = run.manifest.get("leader")
        if leader is None and self.scenario is not None:
            leader = self.scenario.formation.leader
        self._leader0 = int(leader) if leader is not None else int(self._ids[0])
        # The formation graph: the manifest's (directed pairs), else the scenario's with
        # its pinning (what swarm.analysis.report writes into manifests), else a guess for the eye.
        raw_edges = run.manifest.get("edges")
        if raw_edges:
            self._edges = drawn_edges(raw_edges)
        elif self.scenario is not None:
            self._edges = drawn_edges(swarm_report.graph_edges(self.scenario))
        else:
            self._edges = default_edges(self._ids, self.state[0, :, 0:3])

    def _scenario(self, given: Scenario | None) -> tuple[Scenario | None, str | None]:
        """The run's scenario and None, or None and why there is none."""
        scenario = given
        if scenario is None:
            path = self.run_dir / "scenario.toml"
            if not path.exists():
                return None, "no scenario.toml in the run directory"
            try:
                scenario = load_scenario(path)
            except (OSError, ValueError) as exc:  # e.g. written by another version
                return None, f"scenario.toml unreadable: {exc}"
        if sorted(scenario.drone_ids) != sorted(self._ids.tolist()):
            return None, "scenario.toml names other drones than trajectory.npz"
        return scenario, None

    def _formation_errors(self, scenario: Scenario, lead: np.ndarray,
                          losses: list[tuple[int, int]]) -> None:
        """Fill ``formation`` (T, N) and ``formation_rms`` (T,) in the run's drone order,
        against the leader the run recorded ``lead (T,)`` (scenario order), the slots
        re-assigned after the ``losses`` it recorded (:func:`swarm.analysis.rundir.losses_of`)."""
        order = [list(self._ids).index(d) for d in scenario.drone_ids]  # scenario -> run
        pos = self.state[:, order, 0:3]
        alive = self.alive[:, order]
        err = swarm_report.formation_errors(scenario, self.t, pos, lead, alive, losses)
        self.formation[:, order] = err
        self.formation_rms = follower_rms(err, alive, lead)

    # -- the Source interface

    @property
    def drone_ids(self) -> np.ndarray:
        return self._ids

    @property
    def edges(self) -> list[tuple[int, int]]:
        return self._edges

    @property
    def has_wind(self) -> bool:
        return self._has_wind

    @property
    def wind_field(self) -> WindField | None:
        return self._wind_field

    @property
    def formation_note(self) -> str | None:
        return self._formation_note

    @property
    def t_start(self) -> float:
        """First logged time [s]."""
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        """Last logged time [s]."""
        return float(self.t[-1])

    @property
    def duration(self) -> float:
        """``t_end - t_start`` [s]."""
        return self.t_end - self.t_start

    def leader_at(self, t: float) -> int:
        """The manifest's leader, changed by ``leader_change`` events up to ``t``."""
        leader = self._leader0
        for ev in self._events:
            if ev.t > t:
                break
            if ev.kind == "leader_change" and ev.drone_id is not None:
                leader = ev.drone_id
        return leader

    def frame(self, t: float | None = None) -> Frame:
        """The swarm at time t [s] (clamped to the log; None: the end)."""
        t = self.t_end if t is None else min(max(float(t), self.t_start), self.t_end)
        k = int(np.searchsorted(self.t, t, side="right")) - 1
        k = min(max(k, 0), len(self.t) - 1)
        if k + 1 < len(self.t):
            w = (t - self.t[k]) / (self.t[k + 1] - self.t[k])
        else:
            w = 0.0
        if w <= 0.0:
            state, ref = self.state[k].copy(), self.reference[k].copy()
            rotor, wind = self.rotor_speed[k].copy(), self.wind[k].copy()
        else:
            def lerp(a: np.ndarray) -> np.ndarray:
                return a[k] + w * (a[k + 1] - a[k])

            state = lerp(self.state)
            d_ang = _wrap(self.state[k + 1, :, 6:9] - self.state[k, :, 6:9])
            state[:, 6:9] = self.state[k, :, 6:9] + w * d_ang
            ref, rotor, wind = lerp(self.reference), lerp(self.rotor_speed), lerp(self.wind)
        form = (self.formation[k].copy() if w <= 0.0
                else self.formation[k] + w * (self.formation[k + 1] - self.formation[k]))
        return Frame(t=t, drone_ids=self._ids, state=state, reference=ref, rotor_speed=rotor,
                     wind=wind, alive=self.alive[k].copy(), leader=self.leader_at(t),
                     formation=None if self.scenario is None else form)

    def frame_at(self, t: float) -> Frame:
        """The swarm at time t [s] (clamped to the log); the same as :meth:`frame`."""
        return self.frame(t)

    def history(self, t_end: float | None, window: float, max_points: int = 200) -> History:
        t_end = self.t_end if t_end is None else float(t_end)
        lo = int(np.searchsorted(self.t, t_end - window, side="left"))
        hi = int(np.searchsorted(self.t, t_end, side="right"))
        if hi <= lo:
            return History.empty(len(self._ids))
        step = max(1, math.ceil((hi - lo) / max_points))
        idx = np.arange(hi - 1, lo - 1, -step)[::-1]  # always keeps the newest sample
        return History(t=self.t[idx], positions=self.state[idx, :, 0:3],
                       formation=self.formation[idx], formation_rms=self.formation_rms[idx],
                       tracking=self.tracking[idx], tracking_rms=self.tracking_rms[idx],
                       rotor_speed=self.rotor_speed[idx])

    def path(self, drone_id: int, t_end: float | None, max_points: int = 400) -> np.ndarray:
        """(K, 3) the whole path of one drone from the start up to ``t_end`` [m]."""
        t_end = self.t_end if t_end is None else float(t_end)
        hi = int(np.searchsorted(self.t, t_end, side="right"))
        col = int(np.flatnonzero(self._ids == drone_id)[0])
        step = max(1, math.ceil(hi / max_points))
        idx = np.arange(hi - 1, -1, -step)[::-1]
        return self.state[idx, col, 0:3]

    def events(self, t_end: float | None = None) -> list[Event]:
        if t_end is None:
            return list(self._events)
        return [e for e in self._events if e.t <= t_end]

    def stats(self) -> SourceStats:
        return SourceStats()


def is_compare_dir(path: str | Path) -> bool:
    """Whether ``path`` is a compare run directory: ``compare.json`` and no run of its
    own, or at least two controllers' sub-runs."""
    p = Path(path)
    subs = sum((p / c / "trajectory.npz").exists() for c in COMPARE_CONTROLLERS)
    return subs >= 2 or ((p / "compare.json").exists() and not (p / "trajectory.npz").exists())


class CompareSource:
    """The runs of a compare run directory (``swarm compare --out DIR``), on one clock:
    one per controller of ``swarm.analysis.compare.CONTROLLERS`` whose sub-directory exists, in
    that order.

    Args:
        compare_dir: holds ``<controller>/`` run directories and ``compare.json``.

    Raises:
        RunFormatError: no sub-run, or a malformed one.
    """

    def __init__(self, compare_dir: str | Path) -> None:
        self.compare_dir = Path(compare_dir)
        meta_path = self.compare_dir / "compare.json"
        try:
            self.meta: dict[str, Any] = (json.loads(meta_path.read_text())
                                         if meta_path.exists() else {})
        except json.JSONDecodeError as exc:
            raise RunFormatError(f"{meta_path}: not JSON ({exc})") from None
        self.runs: dict[str, ReplaySource] = {
            name: ReplaySource(self.compare_dir / name) for name in COMPARE_CONTROLLERS
            if (self.compare_dir / name).is_dir()}
        if not self.runs:
            raise RunFormatError(f"{self.compare_dir}: none of the run directories "
                                 f"{', '.join(n + '/' for n in COMPARE_CONTROLLERS)}")

    @property
    def sources(self) -> list[ReplaySource]:
        """The runs in display order."""
        return list(self.runs.values())

    @property
    def t_start(self) -> float:
        return min(s.t_start for s in self.sources)

    @property
    def t_end(self) -> float:
        return max(s.t_end for s in self.sources)

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start


def load_source(run_dir: str | Path) -> ReplaySource | CompareSource:
    """A :class:`CompareSource` for a compare directory, else a :class:`ReplaySource`."""
    return CompareSource(run_dir) if is_compare_dir(run_dir) else ReplaySource(run_dir)
