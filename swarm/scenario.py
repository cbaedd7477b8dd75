"""Scenarios: TOML files -> frozen dataclasses, with errors that name file and key.

A scenario is data. Every table maps onto a frozen dataclass by field name; unknown
keys, wrong types and impossible values are rejected with the file and the key path::

    scenarios/line.toml: drone[2].offset_m: expected 3 numbers, got 2

The dataclasses validate their own values (``__post_init__`` raises ``ValueError``
whose message starts with the field name); the loader adds the file and the path.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.control.cascade import ControllerConfig
from swarm.dynamics import Vehicle
from swarm.wind import WindConfig

TRAJECTORIES = ("hover", "waypoints", "circle", "lemniscate")
LEADER_LOSS_POLICIES = ("successor", "hold")
FORMATION_LAWS = ("pva", "pv")
"""``pva``: neighbours' positions, velocities and accelerations (consensus tracking);
``pv``: positions and velocities only (the law before schema 2)."""
FORMATION_FRAMES = ("world", "path")
"""Offsets fixed in the world, or turning with the path's heading."""


class ScenarioError(ValueError):
    """A scenario file that cannot be run; the message names the file and the key."""


class ScenarioWarning(UserWarning):
    """A scenario that runs but is probably not what was meant."""


def _vec3(name: str, v: tuple[float, ...]) -> None:
    if len(v) != 3:
        raise ValueError(f"{name}: expected 3 numbers, got {len(v)}")


@dataclass(frozen=True)
class DroneSpec:
    """One drone: its id, where it starts, where it sits in the formation."""

    id: int  # drone id, unique in the scenario
    initial_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m]
    initial_yaw_rad: float = 0.0  # [rad]
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # formation offset from the leader [m]

    def __post_init__(self) -> None:
        if self.id < 0 or self.id > 65535:
            raise ValueError(f"id: must be in 0..65535, got {self.id}")


@dataclass(frozen=True)
class Trajectory:
    """The leader's path (a single drone's reference)."""

    kind: str = "hover"  # "hover" | "waypoints" | "circle" | "lemniscate"
    position_m: tuple[float, float, float] = (0.0, 0.0, 5.0)  # hover point / centre [m]
    yaw_rad: float = 0.0  # yaw reference for every drone [rad]
    radius_m: float = 5.0  # circle radius / lemniscate half-width [m]
    period_s: float = 40.0  # one lap [s]
    start_s: float = 0.0  # hover at the first point until then [s]
    ramp_s: float = 5.0  # the lap rate ramps up over this long (no velocity step) [s]
    waypoints_m: tuple[tuple[float, float, float], ...] = ()  # [m]
    speed_mps: float = 1.0  # along the waypoint path [m/s]
    accel_mps2: float = 2.0  # corner blends' acceleration limit [m/s^2]
    # How fast the heading (and a path-frame formation with it) may turn at a waypoint
    # corner: a V 6 m deep turning at 10 deg/s moves its tips 1 m/s faster than its leader.
    turn_rate_dps: float = 10.0  # [deg/s]

    def __post_init__(self) -> None:
        if self.kind not in TRAJECTORIES:
            raise ValueError(f"kind: expected one of {TRAJECTORIES}, got {self.kind!r}")
        for name in ("radius_m", "period_s", "speed_mps", "accel_mps2", "turn_rate_dps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if self.ramp_s < 0 or self.start_s < 0:
            raise ValueError("ramp_s: must be >= 0" if self.ramp_s < 0
                             else "start_s: must be >= 0")
        if self.kind == "waypoints" and len(self.waypoints_m) < 2:
            raise ValueError("waypoints_m: a waypoint path needs at least 2 points")


@dataclass(frozen=True)
class Disturbance:
    """The paper's test signal d(t), injected into one translational channel.

    The paper says neither what d is (an acceleration or a force) nor whether its
    argument is ``t`` or ``t - start``; both are options here.
    """

    enabled: bool = False
    start_s: float = 5.0  # switched on at [s]
    axis: str = "x"  # "x" | "y" | "z"
    unit: str = "acceleration"  # "acceleration" (d in m/s^2) | "force" (d in N, / m)
    time: str = "absolute"  # "absolute": d(t) | "shifted": d(t - start_s)
    scale: float = 1.0  # multiplies d

    def __post_init__(self) -> None:
        for name, allowed in (("axis", ("x", "y", "z")),
                              ("unit", ("acceleration", "force")),
                              ("time", ("absolute", "shifted"))):
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"{name}: expected one of {allowed}, got {getattr(self, name)!r}")

    @property
    def reading(self) -> str:
        """Short name of the reading, e.g. ``acceleration/t``."""
        return f"{self.unit}/{'t' if self.time == 'absolute' else 't-5'}"


@dataclass(frozen=True)
class Formation:
    """Leader-following formation: the graph, and what to do when drones are lost.

    ``edges`` are directed: ``[i, j]`` means drone ``i`` listens to drone ``j``.
    ``pinned`` are the followers that hear the leader directly.
    """

    leader: int = 0  # leader's drone id
    edges: tuple[tuple[int, int], ...] = ()  # [listener, talker] drone ids
    pinned: tuple[int, ...] = ()  # followers that hear the leader
    leader_loss: str = "successor"  # "successor" | "hold"
    successor: int = -1  # takes over when the leader is lost; -1 = lowest alive id
    staleness_s: float = 0.5  # real-time mode: older neighbour states are ignored [s]
    law: str = "pva"  # "pva" | "pv": what of the neighbours' states a reference uses
    frame: str = "world"  # "world" | "path": offsets fixed, or turning with the heading

    def __post_init__(self) -> None:
        for name, allowed in (("law", FORMATION_LAWS), ("frame", FORMATION_FRAMES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}: expected one of {allowed}, "
                                 f"got {getattr(self, name)!r}")
        if self.leader_loss not in LEADER_LOSS_POLICIES:
            raise ValueError(f"leader_loss: expected one of {LEADER_LOSS_POLICIES}, "
                             f"got {self.leader_loss!r}")
        for e in self.edges:
            if len(e) != 2:
                raise ValueError(f"edges: each edge is [listener, talker], got {list(e)}")
        if not self.staleness_s > 0:
            raise ValueError(f"staleness_s: must be > 0, got {self.staleness_s}")


@dataclass(frozen=True)
class Scenario:
    """A whole run: vehicles, controllers, drones, formation, wind and timing."""

    name: str
    duration_s: float  # [s]
    drones: tuple[DroneSpec, ...] = field(metadata={"toml": "drone"})
    description: str = ""
    seed: int = 0  # seeds the wind field
    dt_s: float = 0.001  # physics and control step [s]
    log_hz: float = 100.0  # rate of the logged time series [Hz]
    comm_hz: float = 50.0  # neighbour-state exchange rate [Hz]
    vehicle: Vehicle = field(default_factory=Vehicle)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    trajectory: Trajectory = field(default_factory=Trajectory)
    disturbance: Disturbance = field(default_factory=Disturbance)
    wind: WindConfig = field(default_factory=WindConfig)
    formation: Formation = field(default_factory=Formation)

    def __post_init__(self) -> None:
        for name in ("duration_s", "dt_s", "log_hz", "comm_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if not self.drones:
            raise ValueError("drone: a scenario needs at least one [[drone]]")
        for name, hz in (("log_hz", self.log_hz), ("comm_hz", self.comm_hz)):
            ratio = 1.0 / (hz * self.dt_s)
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(f"{name}: must divide the step rate {1 / self.dt_s:g} Hz, "
                                 f"got {hz:g}")
        steps = self.duration_s / self.dt_s
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"duration_s: must be a whole number of dt_s steps, "
                             f"got {self.duration_s}")
        ids = [d.id for d in self.drones]
        for i, d in enumerate(self.drones):
            if ids.index(d.id) != i:
                raise ValueError(f"drone[{i}].id: duplicate id {d.id}")
        f = self.formation
        if f.leader not in ids:
            raise ValueError(f"formation.leader: {f.leader} is not a drone id {ids}")
        for k, (a, b) in enumerate(f.edges):
            for who in (a, b):
                if who not in ids:
                    raise ValueError(f"formation.edges[{k}]: {who} is not a drone id {ids}")
            if a == f.leader:
                raise ValueError(f"formation.edges[{k}]: the leader {a} listens to nobody")
        for k, who in enumerate(f.pinned):
            if who not in ids or who == f.leader:
                raise ValueError(f"formation.pinned[{k}]: {who} is not a follower id")
        if f.successor != -1 and (f.successor not in ids or f.successor == f.leader):
            raise ValueError(f"formation.successor: {f.successor} is not a follower id")
        lost = unreachable_followers(f, ids)
        if lost:
            raise ValueError(f"formation.edges: followers {lost} cannot reach the leader "
                             f"{f.leader} (add edges or pin them)")

    @property
    def steps(self) -> int:
        """Number of physics steps."""
        return round(self.duration_s / self.dt_s)

    @property
    def comm_every(self) -> int:
        """Physics steps per communication period."""
        return round(1.0 / (self.comm_hz * self.dt_s))

    @property
    def log_every(self) -> int:
        """Physics steps per logged sample."""
        return round(1.0 / (self.log_hz * self.dt_s))

    @property
    def drone_ids(self) -> tuple[int, ...]:
        return tuple(d.id for d in self.drones)

    @property
    def leader_index(self) -> int:
        return self.drone_ids.index(self.formation.leader)


def unreachable_followers(f: Formation, ids: list[int]) -> list[int]:
    """Follower ids with no directed path of information from the leader."""
    heard_by: dict[int, set[int]] = {i: set() for i in ids}
    for listener, talker in f.edges:
        heard_by[talker].add(listener)
    heard_by[f.leader] |= set(f.pinned)
    reached, frontier = {f.leader}, [f.leader]
    while frontier:
        for i in heard_by[frontier.pop()] - reached:
            reached.add(i)
            frontier.append(i)
    return [i for i in ids if i not in reached]


# ---------------------------------------------------------------------------- loading


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises:
        ScenarioError: naming the file and the key, for a file that cannot be run.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return parse_scenario(text, str(path))


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse scenario TOML ``text``; ``source`` names it in errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenario = _build(Scenario, data, "", source)
    for w in caught:
        warnings.warn(f"{source}: {w.message}", ScenarioWarning, stacklevel=2)
    return scenario


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario as TOML, every value explicit (what a run directory keeps)."""
    lines: list[str] = []
    _emit(dataclasses.asdict(scenario), [], lines, Scenario)
    return "\n".join(lines) + "\n"


def _toml_key(f: dataclasses.Field) -> str:
    return f.metadata.get("toml", f.name)


def _build(cls: type, data: Any, where: str, source: str) -> Any:
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: {where or 'top level'}: expected a table, "
                            f"got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {_toml_key(f): f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else key
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ScenarioError(f"{source}: {path}: unknown key (known: {known})")
        f = fields[key]
        kwargs[f.name] = _convert(hints[f.name], value, path, source)
    missing = [k for k, f in fields.items() if k not in data
               and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        path = f"{where}.{missing[0]}" if where else missing[0]
        raise ScenarioError(f"{source}: {path}: required key is missing")
    try:
        return cls(**kwargs)
    except ValueError as exc:
        if isinstance(exc, ScenarioError):
            raise
        msg = str(exc)
        # Field-named messages ("mass_kg: ...") become key paths; others stay as said.
        head = msg.split(":", 1)[0]
        prefix = f"{where}." if where else ""
        if head.split(".")[0].split("[")[0] in fields:
            raise ScenarioError(f"{source}: {prefix}{msg}") from None
        raise ScenarioError(f"{source}: {where or 'top level'}: {msg}") from None


def _describe(value: Any) -> str:
    return "an array" if isinstance(value, list) else type(value).__name__


def _convert(tp: Any, value: Any, path: str, source: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(options[0], value, path, source)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, path, source)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"{source}: {path}: expected an array, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]", source)
                         for i, v in enumerate(value))
        if len(value) != len(args):
            kind = "numbers" if all(a in (float, int) for a in args) else "items"
            raise ScenarioError(
                f"{source}: {path}: expected {len(args)} {kind}, got {len(value)}")
        return tuple(_convert(a, v, f"{path}[{i}]", source)
                     for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{source}: {path}: expected a number, got {_describe(value)}")
        if not math.isfinite(value):
            raise ScenarioError(f"{source}: {path}: expected a finite number, got {value}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{source}: {path}: expected an integer, got {_describe(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{source}: {path}: expected true or false, "
                                f"got {_describe(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{source}: {path}: expected a string, got {_describe(value)}")
        return value
    raise TypeError(f"scenario loader: unsupported field type {tp!r} at {path}")


def _emit(data: dict, prefix: list[str], lines: list[str], cls: type) -> None:
    """Write ``data`` (asdict of ``cls``) as TOML: plain keys first, then tables."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    tables = []
    for name, value in data.items():
        key = _toml_key(fields[name])
        tp = hints[name]
        if isinstance(value, dict):
            tables.append((key, value, tp))
        elif isinstance(value, list | tuple) and value and isinstance(value[0], dict):
            tables.append((key, value, typing.get_args(tp)[0]))
        elif value is not None:
            lines.append(f"{key} = {_toml_value(value)}")
    for key, value, tp in tables:
        inner = typing.get_args(tp)[0] if typing.get_origin(tp) else tp
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            inner = next(a for a in typing.get_args(tp) if a is not type(None))
        name = ".".join([*prefix, key])
        if isinstance(value, dict):
            lines.extend(["", f"[{name}]"])
            _emit(value, [*prefix, key], lines, inner)
        else:
            for item in value:
                lines.extend(["", f"[[{name}]]"])
                _emit(item, [*prefix, key], lines, tp)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")
