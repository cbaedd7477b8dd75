"""Scenarios: TOML files -> frozen dataclasses, with errors that name file and key.

A scenario is data. Every table maps onto a frozen dataclass by field name; unknown
keys, wrong types and impossible values are rejected with the file and the key path::

    scenarios/line.toml: drone[2].offset_m: expected 3 numbers, got 2

The dataclasses validate their own values (``__post_init__`` raises ``ValueError``
whose message starts with the field name); the loader adds the file and the path.

The scenarios the project ships (``scenarios/*.toml`` in a clone, ``swarm/scenarios/`` in
an installed wheel) can be named instead of a path: :func:`scenario_path` resolves a name.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import tomllib
import types
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from swarm import setpoints
from swarm.control.config import ControllerConfig
from swarm.model.dynamics import Vehicle
from swarm.model.envelope import Envelope
from swarm.model.wind import WindConfig
from swarm.ranges import MAX_DRONE_ID, check_ranges, fmt, names_drone, spec

TrajectoryKind = Literal["hover", "waypoints", "circle", "lemniscate"]
LeaderLoss = Literal["successor", "hold"]
FormationLaw = Literal["pva", "pv"]
TRAJECTORIES: tuple[TrajectoryKind, ...] = typing.get_args(TrajectoryKind)
LEADER_LOSS_POLICIES: tuple[LeaderLoss, ...] = typing.get_args(LeaderLoss)
FORMATION_LAWS: tuple[FormationLaw, ...] = typing.get_args(FormationLaw)
"""``pva``: neighbours' positions, velocities and accelerations (consensus tracking);
``pv``: positions and velocities only (the law before schema 2)."""
FormationFrame = Literal["world", "path"]
FormationPlan = Literal["shared", "leader"]
FORMATION_FRAMES: tuple[FormationFrame, ...] = typing.get_args(FormationFrame)
FORMATION_PLANS: tuple[FormationPlan, ...] = typing.get_args(FormationPlan)
"""Offsets fixed in the world, or turning with the path's heading."""
SlotAssignment = Literal["keep", "nearest"]
"""At a shape change or a loss: each drone keeps the slot listed for it, or the slots are
re-assigned for the least total distance flown (:mod:`swarm.formation.shapes`)."""
Safety = Literal["none", "cbf"]
"""No filter between drones, or the control-barrier-function filter
(:mod:`swarm.formation.safety`)."""

# Shared ranges (see swarm.ranges): a small quadrotor's world is 100 km across and its
# runs last days at most.
POSITION_M = 1e5  # |coordinate| limit [m]
OFFSET_M = 1e4  # |formation offset| limit [m]
TIME_S = 604800.0  # a week [s]
MAX_ID = MAX_DRONE_ID
MAX_DRONE_STEPS = 1e9  # physics steps x drones: 8 min at the benchmark's 2.2 M drone-steps/s
# Logged samples x drones: each drone-sample is 31 float64 of logs, so about 5 GB.
MAX_LOGGED_SAMPLES = 2e7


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

    id: int = spec(lo=0, hi=MAX_ID, doc="drone id, unique in the scenario")
    initial_position_m: tuple[float, float, float] = spec(  # [m]
        (0.0, 0.0, 0.0), lo=-POSITION_M, hi=POSITION_M, unit="m", doc="where it starts, at rest")
    initial_yaw_rad: float = spec(0.0, lo=-math.tau, hi=math.tau, unit="rad",  # [rad]
                                  doc="its yaw at the start")
    offset_m: tuple[float, float, float] = spec(  # [m]
        (0.0, 0.0, 0.0), lo=-OFFSET_M, hi=OFFSET_M, unit="m",
        doc="formation offset from the leader (world or path frame: formation.frame)")

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class Trajectory:
    """The leader's path (a single drone's reference)."""

    kind: TrajectoryKind = spec("hover", doc="the path's shape")
    position_m: tuple[float, float, float] = spec(  # [m]
        (0.0, 0.0, 5.0), lo=-POSITION_M, hi=POSITION_M, unit="m",
        doc="hover point, or the centre of a circle or lemniscate")
    yaw_rad: float = spec(0.0, lo=-math.tau, hi=math.tau, unit="rad",  # [rad]
                          doc="yaw reference for every drone")
    radius_m: float = spec(5.0, lo=0.01, hi=1e4, unit="m",  # [m]
                           doc="circle radius / lemniscate half-width")
    period_s: float = spec(40.0, lo=0.1, hi=TIME_S, unit="s", doc="one lap")  # [s]
    start_s: float = spec(0.0, lo=0.0, hi=TIME_S, unit="s",  # [s]
                          doc="hover at the first point until then")
    ramp_s: float = spec(5.0, lo=0.0, hi=TIME_S, unit="s",  # [s]
                         doc="the lap rate ramps up over this long (no velocity step)")
    waypoints_m: tuple[tuple[float, float, float], ...] = spec(  # [m]
        (), lo=-POSITION_M, hi=POSITION_M, unit="m",
        doc="the waypoint path's corners, [[x, y, z], ...] (kind = \"waypoints\")")
    # Racing quadrotors reach 50 m/s and 5 g; twice that is the limit.
    speed_mps: float = spec(1.0, lo=0.01, hi=100.0, unit="m/s",  # [m/s]
                            doc="speed along the waypoint path")
    accel_mps2: float = spec(2.0, lo=0.01, hi=100.0, unit="m/s^2",  # [m/s^2]
                             doc="corner blends' acceleration limit")
    # How fast the heading (and a path-frame formation with it) may turn at a waypoint
    # corner: a V 6 m deep turning at 10 deg/s moves its tips 1 m/s faster than its leader.
    # A huge limit is no limit (the turn then spans just the corner's blend): 1e5 allowed.
    turn_rate_dps: float = spec(10.0, lo=0.01, hi=1e5, unit="deg/s",  # [deg/s]
                                doc="heading rate limit at a waypoint corner")

    def __post_init__(self) -> None:
        for name in ("radius_m", "period_s", "speed_mps", "accel_mps2", "turn_rate_dps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        if self.ramp_s < 0 or self.start_s < 0:
            raise ValueError("ramp_s: must be >= 0" if self.ramp_s < 0
                             else "start_s: must be >= 0")
        check_ranges(self)
        if self.kind == "waypoints" and len(self.waypoints_m) < 2:
            raise ValueError("waypoints_m: a waypoint path needs at least 2 points")


@dataclass(frozen=True)
class Disturbance:
    """The paper's test signal d(t), injected into one translational channel.

    The paper says neither what d is (an acceleration or a force) nor whether its
    argument is ``t`` or ``t - start``; both are options here.
    """

    enabled: bool = spec(False, doc="inject d(t) at all")
    start_s: float = spec(5.0, lo=0.0, hi=TIME_S, unit="s", doc="switched on at")  # [s]
    axis: Literal["x", "y", "z"] = spec("x", doc="the channel d enters")
    unit: Literal["acceleration", "force"] = spec(
        "acceleration", doc="d in m/s^2, or d in N (divided by the mass)")
    time: Literal["absolute", "shifted"] = spec("absolute", doc="d(t), or d(t - start_s)")
    # d peaks at about 2.7: 100 times that is 27 g, past any quadrotor's thrust.
    scale: float = spec(1.0, lo=-100.0, hi=100.0, doc="multiplies d")  # [-]
    drones: tuple[int, ...] = spec((), lo=0, hi=MAX_ID,
                                   doc="the drone ids d hits; empty: every drone")

    def __post_init__(self) -> None:
        check_ranges(self)  # (the choices of axis, unit and time too)

    def covers(self, drone_id: int) -> bool:
        """Whether d(t) enters drone ``drone_id`` (when enabled)."""
        return names_drone(self.drones, drone_id)

    @property
    def reading(self) -> str:
        """Short name of the reading, e.g. ``acceleration/t``."""
        return f"{self.unit}/{'t' if self.time == 'absolute' else 't-5'}"


@dataclass(frozen=True)
class Plant:
    """How the vehicle that flies differs from the one the controllers' model knows (the
    [vehicle] table): parameter errors, and a payload picked up mid-flight. The
    controllers are told nothing of either."""

    mass_scale: float = spec(1.0, lo=0.1, hi=10.0,  # [-]
                             doc="the true mass over the model's")
    inertia_scale: float = spec(1.0, lo=0.1, hi=10.0,  # [-]
                                doc="the true inertia (each axis) over the model's")
    payload_kg: float = spec(0.0, lo=0.0, hi=50.0, unit="kg",  # [kg]
                             doc="a mass added at the centre of mass at payload_at_s (0: none)")
    payload_at_s: float = spec(10.0, lo=0.0, hi=TIME_S, unit="s",  # [s]
                               doc="when the payload is picked up")
    drones: tuple[int, ...] = spec((), lo=0, hi=MAX_ID,
                                   doc="the drone ids that fly this vehicle and payload; "
                                       "empty: every drone (the others fly the model)")

    def __post_init__(self) -> None:
        check_ranges(self)

    def covers(self, drone_id: int) -> bool:
        """Whether drone ``drone_id`` flies this true vehicle (else the model's)."""
        return names_drone(self.drones, drone_id)

    def vehicles(self, model: Vehicle) -> tuple[Vehicle, Vehicle]:
        """The true vehicle before and after the payload."""
        before = dataclasses.replace(
            model, mass_kg=model.mass_kg * self.mass_scale,
            inertia_kg_m2=(model.inertia_kg_m2[0] * self.inertia_scale,
                           model.inertia_kg_m2[1] * self.inertia_scale,
                           model.inertia_kg_m2[2] * self.inertia_scale))
        return before, dataclasses.replace(before, mass_kg=before.mass_kg + self.payload_kg)


@dataclass(frozen=True)
class Detour:
    """A leg off the plan that only the leader flies: out by ``offset_m`` over ``ramp_s``
    from ``start_s``, and back over the last ``ramp_s`` of ``duration_s``, its position,
    velocity and acceleration continuous (``swarm/formation/detour.py`` states the law). Detours
    that overlap add up."""

    start_s: float = spec(lo=0.0, hi=TIME_S, unit="s",  # [s]
                          doc="when the leader starts to go out")
    duration_s: float = spec(lo=0.0, hi=TIME_S, unit="s",  # [s]
                             doc="from start_s until it is back on the plan; > 0")
    offset_m: tuple[float, float, float] = spec(  # [m]
        lo=-OFFSET_M, hi=OFFSET_M, unit="m", doc="how far off the plan, in the world frame")
    ramp_s: float = spec(lo=0.0, hi=TIME_S, unit="s",  # [s]
                         doc="the time to go out, and the time to come back; > 0, "
                             "2 ramp_s <= duration_s")

    def __post_init__(self) -> None:
        for name in ("duration_s", "ramp_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {fmt(getattr(self, name))}")
        check_ranges(self)
        if 2.0 * self.ramp_s > self.duration_s:
            raise ValueError(f"ramp_s: going out and back (2 x {fmt(self.ramp_s)} s) takes "
                             f"longer than duration_s ({fmt(self.duration_s)} s)")


@dataclass(frozen=True)
class Leader:
    """What the leader alone is told: detours off the plan, and how a pilot may steer it
    (:mod:`swarm.formation.steering`). The followers never are (under consensus they follow the
    leader where it is), nor is a successor (it was a follower): after the leader is
    lost nobody flies the detours."""

    detours: tuple[Detour, ...] = spec((), toml="detour",
                                       doc="legs off the plan, one [[leader.detour]] each")
    max_speed_mps: float = spec(3.0, lo=1e-3, hi=50.0, unit="m/s",  # [m/s]
                                doc="steering: the fastest a steered drone is taken")
    max_accel_mps2: float = spec(2.0, lo=1e-3, hi=20.0, unit="m/s^2",  # [m/s^2]
                                 doc="steering: the hardest a steered drone is accelerated")
    steerable: tuple[int, ...] = spec((), lo=0, hi=MAX_ID,
                                      doc="steering: drone ids besides the leader that "
                                          "accept setpoints")
    steering: str = spec("", doc="steering: a steering.jsonl the run replays (unless "
                                 "--steer names another), relative to the scenario's "
                                 "folder; empty: none")

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class ShapeChange:
    """The formation changes shape in flight: from the first exchange at or after ``t_s``
    every slot blends to its new offset over ``duration_s`` (C2: the quintic smoothstep
    of the detours, :mod:`swarm.formation.shapes`), in its frame if it names one (from
    the world frame into the path frame, say), and a new graph, if given, holds, for
    every drone at the same tick."""

    t_s: float = spec(lo=0.0, hi=TIME_S, unit="s",  # [s]
                      doc="the blend starts at the first exchange at or after this")
    duration_s: float = spec(lo=0.0, hi=TIME_S, unit="s",  # [s]
                             doc="how long each slot takes to its new place; > 0")
    offsets_m: tuple[tuple[float, float, float], ...] = spec(  # [m]
        lo=-OFFSET_M, hi=OFFSET_M, unit="m", toml="offsets",
        doc="the new offsets, one per [[drone]] in their order (in the change's frame)")
    edges: tuple[tuple[int, int], ...] | None = spec(
        None, lo=0, hi=MAX_ID, doc="a new graph's [listener, talker] ids; left out: the "
                                   "graph stays")
    pinned: tuple[int, ...] | None = spec(None, lo=0, hi=MAX_ID,
                                          doc="the new graph's pinned followers (with edges)")
    frame: FormationFrame | None = spec(None, doc="the frame the new offsets are in, "
                                                  "\"world\" or \"path\"; left out: the "
                                                  "one before")

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise ValueError(f"duration_s: must be > 0, got {fmt(self.duration_s)}")
        check_ranges(self)
        for k, o in enumerate(self.offsets_m):
            _vec3(f"offsets[{k}]", o)
        if self.pinned is not None and self.edges is None:
            raise ValueError("pinned: a new graph needs its edges too")
        if self.frame is not None and self.frame not in FORMATION_FRAMES:
            raise ValueError(f"frame: expected one of {list(FORMATION_FRAMES)}, "
                             f"got {self.frame!r}")
        for e in self.edges or ():
            if len(e) != 2:
                raise ValueError(f"edges: each edge is [listener, talker], got {list(e)}")

    def formation(self, f: Formation) -> Formation:
        """``f`` with this change's graph (its own if the change gives none)."""
        if self.edges is None:
            return f
        return dataclasses.replace(f, edges=self.edges, pinned=self.pinned or (), changes=())


@dataclass(frozen=True)
class Loss:
    """A drone lost on purpose (a scripted fault): at the first exchange at or after
    ``t_s`` it stops and is taken away (its logs end there), and every other drone drops
    it from the graph at that exchange, in-process and in a launch alike."""

    t_s: float = spec(lo=0.0, hi=TIME_S, unit="s", doc="when it is lost")  # [s]
    drone: int = spec(lo=0, hi=MAX_ID, doc="the drone id lost")

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class Formation:
    """Leader-following formation: the graph, and what to do when drones are lost.

    ``edges`` are directed: ``[i, j]`` means drone ``i`` listens to drone ``j``.
    ``pinned`` are the followers that hear the leader directly.
    """

    leader: int = spec(0, lo=0, hi=MAX_ID, doc="the leader's drone id")
    edges: tuple[tuple[int, int], ...] = spec(
        (), lo=0, hi=MAX_ID, doc="[listener, talker] drone ids: the listener hears the talker")
    pinned: tuple[int, ...] = spec((), lo=0, hi=MAX_ID, doc="followers that hear the leader")
    leader_loss: LeaderLoss = spec("successor", doc="when the leader is lost: a successor "
                                                   "leads, or all hold")
    successor: int = spec(-1, lo=-1, hi=MAX_ID,
                          doc="takes over when the leader is lost; -1 = lowest alive id")
    staleness_s: float = spec(0.5, lo=1e-3, hi=3600.0, unit="s",  # [s]
                              doc="real-time mode: older neighbour states are ignored")
    law: FormationLaw = spec("pva", doc="what of the neighbours' states a reference uses")
    plan: FormationPlan = spec("shared",
                     doc="every drone knows the plan, or only the leader does (the followers "
                         "fly on what they hear)")
    frame: FormationFrame = spec("world", doc="offsets fixed in the world, or turning with "
                                              "the heading")
    # The paper's vehicle is 0.4 m between opposite rotor hubs: half a metre apart, the
    # propellers of two such drones all but touch.
    min_separation_m: float = spec(0.5, lo=0.01, hi=100.0, unit="m",  # [m]
                                   doc="two drones closer than this are too close: the "
                                       "run reports how long any pair was, and the "
                                       "safety filter keeps them apart")
    changes: tuple[ShapeChange, ...] = spec(
        (), toml="change", doc="shape changes in flight, one [[formation.change]] each, in "
                               "time order")
    assign: SlotAssignment = spec("keep", doc="at a change or a loss: each drone keeps its "
                                              "listed slot, or the nearest slots are taken")
    regroup_s: float = spec(4.0, lo=1e-3, hi=TIME_S, unit="s",  # [s]
                            doc="assign = \"nearest\": how long the blend to the new slots "
                                "takes after a loss")
    safety: Safety = spec("none", doc="keep drones apart with a control-barrier-function "
                                      "filter, or not")
    safety_radius_m: float = spec(3.0, lo=0.02, hi=1000.0, unit="m",  # [m]
                                  doc="safety: the filter holds off every drone heard "
                                      "within this; > min_separation_m")
    # The barrier's poles at the position loop's speed (kp = kd = 5: poles at -1.4 and
    # -3.6 rad/s): slower, it brakes drones that are not closing on anyone (at 1.5 m a
    # rate of 2 holds a neighbour's lateral 1.3 m/s^2 as too much); it must still hear a
    # drone closing at u m/s from (u + sqrt(u^2 + rate^2 d^2)) / rate away: 1.4 m for
    # 3 m/s at d = 0.5 m and rate 5, within the default radius.
    safety_rate_per_s: float = spec(5.0, lo=0.01, hi=100.0, unit="1/s",  # [1/s]
                                    doc="safety: the barrier's rate (how early it brakes)")

    def __post_init__(self) -> None:
        for e in self.edges:
            if len(e) != 2:
                raise ValueError(f"edges: each edge is [listener, talker], got {list(e)}")
        if not self.staleness_s > 0:
            raise ValueError(f"staleness_s: must be > 0, got {self.staleness_s}")
        check_ranges(self)  # (the choices of leader_loss, law and frame too)
        if self.plan == "leader" and self.law != "pva":
            raise ValueError(f"plan: 'leader' flies the pva law (its followers need the "
                             f"talkers' accelerations), got law {self.law!r}")
        if self.safety == "cbf" and not self.safety_radius_m > self.min_separation_m:
            raise ValueError(f"safety_radius_m: {fmt(self.safety_radius_m)} m must be more "
                             f"than min_separation_m ({fmt(self.min_separation_m)} m)")
        for k, (a, b) in enumerate(itertools.pairwise(self.changes)):
            if b.t_s < a.t_s:
                raise ValueError(f"change[{k + 1}].t_s: {fmt(b.t_s)} s is before the change "
                                 f"before it ({fmt(a.t_s)} s): list them in time order")
        frames = {self.frame, *(c.frame for c in self.changes if c.frame is not None)}
        if self.changes and self.plan == "leader" and "path" in frames:
            raise ValueError("change: shape changes in the path frame need formation.plan = "
                             "'shared' (a follower told no plan has no heading to turn the "
                             "blend by)")


@dataclass(frozen=True)
class Scenario:
    """A whole run: vehicles, controllers, drones, formation, wind and timing."""

    name: str = spec(doc="names the run (and its run directory)")
    duration_s: float = spec(lo=1e-5, hi=TIME_S, unit="s", doc="simulated time")  # [s]
    drones: tuple[DroneSpec, ...] = spec(toml="drone", doc="the drones, one [[drone]] each")
    description: str = spec("", doc="one line for people")
    seed: int = spec(0, lo=0, hi=2**63 - 1, doc="seeds the wind field")  # numpy wants >= 0
    # A step of 0.1 s is already too slow for the attitude loops; 10 us is plenty fine.
    dt_s: float = spec(0.001, lo=1e-5, hi=0.1, unit="s",  # [s]
                       doc="physics and control step")
    log_hz: float = spec(100.0, lo=1e-6, hi=1e5, unit="Hz",  # [Hz]
                         doc="rate of the logged time series; divides 1/dt_s")
    comm_hz: float = spec(50.0, lo=1e-6, hi=1e5, unit="Hz",  # [Hz]
                          doc="neighbour-state exchange rate; divides 1/dt_s")
    vehicle: Vehicle = field(default_factory=Vehicle)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    trajectory: Trajectory = field(default_factory=Trajectory)
    leader: Leader = field(default_factory=Leader)  # what only the leader flies
    disturbance: Disturbance = field(default_factory=Disturbance)
    wind: WindConfig = field(default_factory=WindConfig)
    formation: Formation = field(default_factory=Formation)
    envelope: Envelope = field(default_factory=Envelope)  # when a drone has crashed
    plant: Plant = field(default_factory=Plant)  # the true vehicle, if not the model
    losses: tuple[Loss, ...] = spec((), toml="loss",
                                    doc="drones lost on purpose, one [[loss]] each")

    def __post_init__(self) -> None:
        check_ranges(self)
        if not self.drones:
            raise ValueError("drone: a scenario needs at least one [[drone]]")
        self._check_plant()
        rates = [("log_hz", self.log_hz), ("comm_hz", self.comm_hz)]
        if self.wind.blows:  # (a calm scenario samples nothing)
            rates.append(("wind.sample_hz", self.wind.sample_hz))
        for name, hz in rates:
            if hz * self.dt_s > 1.0 + 1e-9:
                raise ValueError(f"{name}: {fmt(hz)} Hz is faster than the step rate "
                                 f"{fmt(1 / self.dt_s)} Hz (1/dt_s)")
            ratio = 1.0 / (hz * self.dt_s)
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(f"{name}: must divide the step rate {1 / self.dt_s:g} Hz, "
                                 f"got {hz:g}")
        steps = self.duration_s / self.dt_s
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"duration_s: must be a whole number of dt_s steps, "
                             f"got {self.duration_s}")
        self.controller.check_rate(self.dt_s)
        self._check_size()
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
        named_ids = [("disturbance.drones", self.disturbance.drones),
                     ("plant.drones", self.plant.drones),
                     ("leader.steerable", self.leader.steerable),
                     *((f"wind.gusts[{g}].drones", gust.drones)
                       for g, gust in enumerate(self.wind.gusts))]
        for table, named in named_ids:
            for k, who in enumerate(named):
                if who not in ids:
                    raise ValueError(f"{table}[{k}]: {who} is not a drone id {ids}")
                if named.index(who) != k:
                    raise ValueError(f"{table}[{k}]: duplicate id {who}")
        lost = unreachable_followers(f, ids)
        if lost:
            raise ValueError(f"formation.edges: followers {lost} cannot reach the leader "
                             f"{f.leader} (add edges or pin them)")
        self._check_changes(ids)
        for k, loss in enumerate(self.losses):
            if loss.drone not in ids:
                raise ValueError(f"loss[{k}].drone: {loss.drone} is not a drone id {ids}")
            if [q.drone for q in self.losses].index(loss.drone) != k:
                raise ValueError(f"loss[{k}].drone: drone {loss.drone} is lost twice")
            if loss.t_s >= self.duration_s:
                raise ValueError(f"loss[{k}].t_s: {fmt(loss.t_s)} s is not within the run "
                                 f"({fmt(self.duration_s)} s)")

    def _check_changes(self, ids: list[int]) -> None:
        """Each shape change gives an offset per drone, and a graph in which every
        follower reaches the leader."""
        f = self.formation
        for c, change in enumerate(f.changes):
            where = f"formation.change[{c}]"
            if len(change.offsets_m) != len(ids):
                raise ValueError(f"{where}.offsets: expected {len(ids)} offsets (one per "
                                 f"[[drone]], in their order), got {len(change.offsets_m)}")
            if change.edges is None:
                continue
            for k, (a, b) in enumerate(change.edges):
                for who in (a, b):
                    if who not in ids:
                        raise ValueError(f"{where}.edges[{k}]: {who} is not a drone id {ids}")
                if a == f.leader:
                    raise ValueError(f"{where}.edges[{k}]: the leader {a} listens to nobody")
            for k, who in enumerate(change.pinned or ()):
                if who not in ids or who == f.leader:
                    raise ValueError(f"{where}.pinned[{k}]: {who} is not a follower id")
            lost = unreachable_followers(change.formation(f), ids)
            if lost:
                raise ValueError(f"{where}.edges: followers {lost} cannot reach the leader "
                                 f"{f.leader} (add edges or pin them)")

    def _check_size(self) -> None:
        """At least one logged sample and one exchange, and a run that fits memory."""
        for what, every in (("log", self.log_every), ("communication", self.comm_every)):
            if self.steps < every:
                raise ValueError(
                    f"duration_s: {fmt(self.duration_s)} s is shorter than one {what} period "
                    f"({fmt(every * self.dt_s)} s); lengthen it or raise "
                    f"{'log_hz' if what == 'log' else 'comm_hz'}")
        n = len(self.drones)
        if self.steps * n > MAX_DRONE_STEPS:
            raise ValueError(
                f"duration_s: {self.steps} steps x {n} drones is more than "
                f"{fmt(MAX_DRONE_STEPS)} drone-steps; shorten duration_s or raise dt_s")
        samples = self.steps // self.log_every + 1
        if samples * n > MAX_LOGGED_SAMPLES:
            raise ValueError(
                f"log_hz: {samples} logged samples x {n} drones is more than "
                f"{fmt(MAX_LOGGED_SAMPLES)} (about 5 GB of logs); lower log_hz or "
                f"shorten duration_s")

    @property
    def steps(self) -> int:
        """Number of physics steps."""
        return round(self.duration_s / self.dt_s)

    @property
    def comm_every(self) -> int:
        """Physics steps per communication period."""
        return round(1.0 / (self.comm_hz * self.dt_s))

    @property
    def wind_every(self) -> int:
        """Physics steps per sample of the air velocity at a drone."""
        return round(1.0 / (self.wind.sample_hz * self.dt_s))

    @property
    def log_every(self) -> int:
        """Physics steps per logged sample."""
        return round(1.0 / (self.log_hz * self.dt_s))

    def _check_plant(self) -> None:
        """The vehicle that flies, before and after its payload, must be one (its rotors
        must lift it): said now, naming the key, not when a run builds it."""
        p = self.plant
        try:
            dataclasses.replace(p, payload_kg=0.0).vehicles(self.vehicle)
        except ValueError as exc:
            raise ValueError(f"plant.mass_scale: {p.mass_scale} times the vehicle's mass: "
                             f"{exc}") from None
        try:
            p.vehicles(self.vehicle)
        except ValueError as exc:
            raise ValueError(f"plant.payload_kg: {p.payload_kg} kg more: {exc}") from None

    @property
    def drone_ids(self) -> tuple[int, ...]:
        return tuple(d.id for d in self.drones)

    @property
    def steerable_ids(self) -> tuple[int, ...]:
        """The drones that accept setpoints: the leader, and ``leader.steerable``."""
        leader = self.formation.leader
        return (leader, *[i for i in self.leader.steerable if i != leader])

    @property
    def leader_index(self) -> int:
        return self.drone_ids.index(self.formation.leader)


def summary(s: Scenario) -> str:
    """``3 drones, 60 s, dt 0.001 s (60000 steps), log 100 Hz, comm 50 Hz, ladrc, circle``."""
    n = len(s.drones)
    return (f"{n} drone{'s' if n != 1 else ''}, {fmt(s.duration_s)} s, dt {fmt(s.dt_s)} s "
            f"({s.steps} steps), log {fmt(s.log_hz)} Hz, comm {fmt(s.comm_hz)} Hz, "
            f"{s.controller.kind}, {s.trajectory.kind}")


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


def shipped_folder() -> Path | None:
    """Where the shipped scenarios are: ``swarm/scenarios/`` in an installed wheel (the
    build maps the top-level ``scenarios/`` there), else the clone's ``scenarios/`` beside
    the package; None if neither exists."""
    package = Path(__file__).resolve().parent
    for folder in (package / "scenarios", package.parent / "scenarios"):
        if folder.is_dir():
            return folder
    return None


def shipped_scenarios() -> dict[str, Path]:
    """The shipped scenarios by name (the file's stem), in name order."""
    folder = shipped_folder()
    return {} if folder is None else {p.stem: p for p in sorted(folder.glob("*.toml"))}


def scenario_path(arg: str | Path) -> Path:
    """The file a scenario argument names: an existing file is itself; a bare name (no
    folder; ``.toml`` optional) that is no file here is the shipped scenario of that name;
    any other path is returned as it is (reading it says what is wrong).

    Raises:
        ScenarioError: a bare name that is neither a file nor a shipped scenario, in one
            line that lists the shipped names.
    """
    path = Path(arg)
    if path.is_file() or path.parent != Path("."):
        return path
    shipped = shipped_scenarios()
    name = path.name.removesuffix(".toml")
    if name in shipped:
        return shipped[name]
    raise ScenarioError(f"{arg}: no such file, and no shipped scenario of that name "
                        f"(shipped: {', '.join(shipped) or 'none found'})")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file, or the shipped scenario a bare name names
    (:func:`scenario_path`).

    Raises:
        ScenarioError: naming the file and the key, for a file that cannot be run.
    """
    path = scenario_path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return parse_scenario(text, str(path), path.parent)


def parse_scenario(text: str, source: str = "<string>", folder: Path | None = None
                   ) -> Scenario:
    """Parse scenario TOML ``text``; ``source`` names it in errors, and a relative
    ``leader.steering`` is found in ``folder`` (default: the working folder)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}{_toml_line(text, exc)}") from None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenario = _build(Scenario, data, "", source)
    for w in caught:
        warnings.warn(f"{source}: {w.message}", ScenarioWarning, stacklevel=2)
    if not scenario.leader.steering:
        return scenario
    # Its recorded steering, found and checked now (a run must not fail later on it).
    log = ((folder or Path.cwd()) / scenario.leader.steering).resolve()
    try:
        setpoints.read(log, scenario.steerable_ids)
    except ValueError as exc:
        raise ScenarioError(f"{source}: leader.steering: {exc}") from None
    return dataclasses.replace(scenario,
                               leader=dataclasses.replace(scenario.leader, steering=str(log)))


def _toml_line(text: str, exc: tomllib.TOMLDecodeError) -> str:
    """``: 'the line'`` the parser stopped at (a duplicate key is then named), or ''."""
    m = re.search(r"\(at line (\d+), column \d+\)", str(exc))
    lines = text.splitlines()
    if m is None or not 0 < int(m.group(1)) <= len(lines):
        return ""
    line = lines[int(m.group(1)) - 1].strip()
    return f": {line[:80]!r}" if line else ""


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
    fields = {_toml_key(f): f for f in dataclasses.fields(cls) if not f.metadata.get("tables")}
    # Tables a class takes besides its fields (the registered controllers' parameters).
    extra = cls.extra_tables() if hasattr(cls, "extra_tables") else {}
    kwargs: dict[str, Any] = {}
    tables = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else key
        if key not in fields and key in extra:
            tables[key] = _build(extra[key], value, path, source)
            continue
        if key not in fields:
            known = ", ".join(sorted([*fields, *extra]))
            raise ScenarioError(f"{source}: {path}: unknown key (known: {known})")
        f = fields[key]
        kwargs[f.name] = _convert(hints[f.name], value, path, source)
    if tables:
        kwargs["custom"] = tuple(sorted(tables.items()))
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
        return _build(typing.cast(type, tp), value, path, source)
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
        if isinstance(value, int) and abs(value) > 10**300:
            raise ScenarioError(f"{source}: {path}: expected a finite number, got an "
                                f"integer of {len(str(abs(value)))} digits")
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
    if tp is str or typing.get_origin(tp) is typing.Literal:  # (a Literal: its choices are
        if not isinstance(value, str):  # checked by check_ranges, naming them)
            raise ScenarioError(f"{source}: {path}: expected a string, got {_describe(value)}")
        return value
    raise TypeError(f"scenario loader: unsupported field type {tp!r} at {path}")


def _emit(data: dict, prefix: list[str], lines: list[str], cls: type) -> None:
    """Write ``data`` (asdict of ``cls``) as TOML: plain keys first, then tables."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    tables: list[tuple[str, Any, Any]] = []
    for name, value in data.items():
        key = _toml_key(fields[name])
        tp = hints[name]
        if fields[name].metadata.get("tables"):  # (name, table) pairs, each its own table
            extra = cls.extra_tables()  # type: ignore[attr-defined]
            tables += [(k, v, extra[k]) for k, v in value]
        elif isinstance(value, dict):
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
