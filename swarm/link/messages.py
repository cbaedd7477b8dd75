"""The wire format: the one place that encodes and decodes the bytes drones exchange.

Every message is little-endian and starts with the same 8-byte header::

    offset  size  field
    0       4     magic  b"LSWM"
    4       2     u16    schema version (``SCHEMA_VERSION``)
    6       1     u8     kind (1 = state, 2 = control, 3 = tick, 4 = steer, 5 = gate)
    7       1     u8     n, the run id's length in bytes (1..32)
    8       n     ascii  run id, ``[A-Za-z0-9_-]{1,32}``

then a fixed body per kind:

* state (254 bytes): u16 drone_id, u32 flags, u64 tick, f64 t, then 29 f64:
  state (12), disturbance (4), reference (3), rotor_speed (4), acceleration (3),
  heading (2), wall_s (1).
* control (21 bytes): u8 command code, i32 drone_id, f64 t, f64 value.
* tick (the star topology's combined message): u64 tick, u16 count, then ``count``
  times a u16 length and a state message of that tick, header included.
* steer (39 bytes): u16 drone_id, u8 setpoint kind (1 = position, 2 = velocity), u32
  seq, then 4 f64: the setpoint (3) and wall_s (1).
* gate (a cockpit launch's): u32 seq, u64 gate tick, then the actions so far as one
  strict-JSON array of objects (UTF-8), to the payload's end.

A decoder accepts a payload only if its length is exactly the header's plus the body's
(a gate's JSON must parse whole),
so any truncation or trailing garbage is rejected. Float arrays may hold any IEEE value
(NaN marks "no estimate"); the simulation time ``t`` must be finite.

The messages are frozen dataclasses whose arrays are read-only float64 copies, so a
message can be shared between threads and kept in a buffer without defensive copies.
"""

from __future__ import annotations

import enum
import json
import math
import re
import struct
from dataclasses import dataclass, field
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from swarm.model.dynamics import N_STATE
from swarm.ranges import MAX_DRONE_ID
from swarm.setpoints import SetpointKind

__all__ = [
    "MAGIC",
    "MAX_DRONE_ID",
    "RUN_ID_PATTERN",
    "SCHEMA_VERSION",
    "Bit",
    "Command",
    "ControlMessage",
    "Flags",
    "GateMessage",
    "LinkReport",
    "MessageError",
    "MessageKind",
    "SchemaVersionError",
    "StateHead",
    "StateMessage",
    "SteerMessage",
    "TickEntry",
    "decode",
    "decode_control",
    "decode_gate",
    "decode_report",
    "decode_state",
    "decode_steer",
    "decode_tick",
    "encode",
    "encode_control",
    "encode_gate",
    "encode_report",
    "encode_state",
    "encode_steer",
    "encode_tick",
    "join_tick",
    "own_state",
    "peek_state",
    "split_tick",
    "validate_run_id",
]

SCHEMA_VERSION = 3
"""Bumped on any change of the layout; a decoder rejects every other version
(2: the state carries the commanded acceleration and the sender's wall clock; 3: the
heading of the formation's frame as the sender flies it)."""

MAGIC = b"LSWM"
"""The first four bytes of every message (ladrc-swarm message)."""

RUN_ID_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,32}")
"""A run id: 1 to 32 ascii letters, digits, ``_`` or ``-`` (safe in a Zenoh key)."""

STATE_DIM = N_STATE
DISTURBANCE_DIM = 4
REFERENCE_DIM = 3
ROTOR_DIM = 4
ACCELERATION_DIM = 3
HEADING_DIM = 2
_N_FLOATS = (STATE_DIM + DISTURBANCE_DIM + REFERENCE_DIM + ROTOR_DIM + ACCELERATION_DIM
             + HEADING_DIM + 1)

_HEADER = struct.Struct("<4sHBB")
_STATE_SCALARS = struct.Struct("<HIQd")  # drone_id, flags, tick, t
_STATE_BODY = struct.Struct(f"<HIQd{_N_FLOATS}d")
_CONTROL_BODY = struct.Struct("<Bidd")
_STEER_BODY = struct.Struct("<HBI4d")  # drone_id, kind, seq, setpoint (3), wall_s
_UINT64_MAX = 2**64 - 1
_UINT32_MAX = 2**32 - 1


class MessageError(ValueError):
    """A payload that is not a valid message of the expected kind."""


class SchemaVersionError(MessageError):
    """A well-formed header that carries another schema version.

    Attributes:
        version: the version found in the payload.
    """

    def __init__(self, version: int) -> None:
        super().__init__(
            f"unsupported schema version {version} (this build speaks {SCHEMA_VERSION})"
        )
        self.version = version


class MessageKind(enum.IntEnum):
    """The kind byte of the header."""

    STATE = 1
    CONTROL = 2
    TICK = 3
    STEER = 4
    GATE = 5
    REPORT = 6


class Flags(enum.IntFlag):
    """Status bits of a :class:`StateMessage` (u32 on the wire)."""

    LEADER = 1
    """The sender is the formation leader."""
    STOPPING = 2
    """The sender is finishing its run (last messages)."""
    CRASHED = 4
    """The sender's plant left its flight envelope (:mod:`swarm.model.envelope`: ground, flip,
    a diverged state): its last message; the others drop it as a lost drone."""
    SATURATED = 8
    """A rotor limit bound during the last communication period."""
    RESEND = 16
    """A repeat of an already sent tick, sent on a timer for late joiners."""
    FILTERED = 32
    """The safety filter (``formation.safety``) changed the sender's command during the
    last communication period."""


class Bit:
    """The :class:`Flags` as plain ints, for what runs every tick: an ``IntFlag``'s
    operators cost a Python call each (a few microseconds of a drone's tick)."""

    LEADER, STOPPING, CRASHED = int(Flags.LEADER), int(Flags.STOPPING), int(Flags.CRASHED)
    SATURATED, RESEND, FILTERED = int(Flags.SATURATED), int(Flags.RESEND), int(Flags.FILTERED)


class Command(enum.StrEnum):
    """The closed set of :class:`ControlMessage` commands.

    (Schema 1 also had ``abort``, handled as ``stop``, and ``leader``, which nothing
    sent: a leader's successor is chosen by every drone alike, by the scenario's rule,
    on the tick it sees the loss, so a command could only race it.)
    """

    START = "start"
    """Begin the run (drone_id -1) at simulation time ``t``."""
    STOP = "stop"
    """Finish the run gracefully: write results and exit."""
    DROP = "drop"
    """Remove ``drone_id`` from the communication graph (simulated link or drone loss)."""
    START_GATED = "start_gated"
    """Begin the run as ``start`` does, every drone flying no tick past the launcher's
    gate (:class:`GateMessage`: a launch with a cockpit). A drone learns it here, so one
    that joins from elsewhere (``swarm agent``) needs no flag for it."""


_COMMAND_CODES: dict[str, int] = {c.value: i + 1 for i, c in enumerate(Command)}
_COMMANDS_BY_CODE: dict[int, Command] = {i + 1: c for i, c in enumerate(Command)}


def validate_run_id(run_id: str) -> str:
    """Check a run id.

    Args:
        run_id: the candidate.

    Returns:
        ``run_id`` unchanged.

    Raises:
        ValueError: if it is not a str matching ``[A-Za-z0-9_-]{1,32}``.
    """
    if not isinstance(run_id, str) or RUN_ID_PATTERN.fullmatch(run_id) is None:
        raise ValueError(
            f"run id must match [A-Za-z0-9_-]{{1,32}} (no '/', '*', '$', ...), got {run_id!r}"
        )
    return run_id


@lru_cache(maxsize=128)
def _header(run_id: str, kind: MessageKind) -> bytes:
    validate_run_id(run_id)
    raw = run_id.encode("ascii")
    return _HEADER.pack(MAGIC, SCHEMA_VERSION, kind, len(raw)) + raw


@lru_cache(maxsize=64)
def _decode_run_id(raw: bytes) -> str:
    try:
        run_id = raw.decode("ascii")
    except UnicodeDecodeError:
        raise MessageError(f"run id is not ascii: {raw!r}") from None
    if RUN_ID_PATTERN.fullmatch(run_id) is None:
        raise MessageError(f"run id has characters outside [A-Za-z0-9_-]: {run_id!r}")
    return run_id


def _float_vector(name: str, value: object, n: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected {n} floats, got {value!r}") from exc
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    arr.flags.writeable = False
    return arr


def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name}: expected an int, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name}: expected {lo}..{hi}, got {value}")


def _check_finite(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name}: expected a float, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value}")


_ARRAY_FIELDS = ("state", "disturbance", "reference", "rotor_speed", "acceleration",
                 "heading")


@dataclass(frozen=True, slots=True, eq=False)
class StateMessage:
    """One drone's state at one communication tick.

    Arrays are converted to read-only float64 copies on construction. Two messages are
    equal when every field is, arrays compared by value with NaN equal to NaN (so a
    decoded message equals the one that was encoded); messages are not hashable.
    """

    run_id: str
    """The launch's run id, ``[A-Za-z0-9_-]{1,32}``."""
    drone_id: int
    """The sender, 0..65535."""
    tick: int
    """Communication tick k (>= 0); the lock-step barrier is on this number."""
    t: float
    """Simulation time of the state [s] (finite)."""
    state: np.ndarray
    """(12,) ``[x, y, z, vx, vy, vz, theta, phi, psi, p_theta, p_phi, p_psi]``
    [m, m/s, rad, rad/s] in the world frame (theta pitch, phi roll, psi yaw)."""
    disturbance: np.ndarray
    """(4,) LESO total-disturbance estimates for (z, theta, phi, psi); NaN if none."""
    reference: np.ndarray
    """(3,) the drone's current position reference [m]."""
    rotor_speed: np.ndarray
    """(4,) rotor speeds [rad/s]."""
    flags: int = 0
    """:class:`Flags` bits (u32)."""
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(ACCELERATION_DIM))
    """(3,) the acceleration its outer loop commanded in the last sample [m/s^2], world
    frame, net of the disturbance it expects to cancel: what a neighbour's ``pva``
    reference feeds forward (zero from a sender that commands none)."""
    heading: np.ndarray = field(default_factory=lambda: np.zeros(HEADING_DIM))
    """(2,) the heading of the formation's path frame as the sender flies it [rad] and its
    rate [rad/s]: how a follower that is told no plan turns its offset
    (``formation.plan = "leader"``; zero in the world frame)."""
    wall_s: float = 0.0
    """The sender's wall clock (Unix time) when it built the message [s]; 0: not given.
    Across machines a receiver's delay figures are only as good as the clocks' sync."""

    def __post_init__(self) -> None:
        validate_run_id(self.run_id)
        _check_int("drone_id", self.drone_id, 0, MAX_DRONE_ID)
        _check_int("tick", self.tick, 0, _UINT64_MAX)
        _check_finite("t", self.t)
        _check_int("flags", self.flags, 0, _UINT32_MAX)
        object.__setattr__(self, "drone_id", int(self.drone_id))
        object.__setattr__(self, "tick", int(self.tick))
        object.__setattr__(self, "t", float(self.t))
        object.__setattr__(self, "flags", int(self.flags))
        object.__setattr__(self, "state", _float_vector("state", self.state, STATE_DIM))
        object.__setattr__(
            self, "disturbance", _float_vector("disturbance", self.disturbance, DISTURBANCE_DIM)
        )
        object.__setattr__(
            self, "reference", _float_vector("reference", self.reference, REFERENCE_DIM)
        )
        object.__setattr__(
            self, "rotor_speed", _float_vector("rotor_speed", self.rotor_speed, ROTOR_DIM)
        )
        object.__setattr__(self, "acceleration",
                           _float_vector("acceleration", self.acceleration, ACCELERATION_DIM))
        object.__setattr__(self, "heading", _float_vector("heading", self.heading, HEADING_DIM))
        object.__setattr__(self, "wall_s", float(self.wall_s))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, StateMessage):
            return NotImplemented
        return (
            self.run_id == other.run_id
            and self.drone_id == other.drone_id
            and self.tick == other.tick
            and self.t == other.t
            and self.flags == other.flags
            and all(
                np.array_equal(getattr(self, f), getattr(other, f), equal_nan=True)
                for f in _ARRAY_FIELDS
            )
            and (self.wall_s == other.wall_s or (self.wall_s != self.wall_s
                                                  and other.wall_s != other.wall_s))
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def position(self) -> np.ndarray:
        """(3,) ``[x, y, z]`` [m]."""
        return self.state[0:3]

    @property
    def velocity(self) -> np.ndarray:
        """(3,) ``[vx, vy, vz]`` [m/s]."""
        return self.state[3:6]

    def has(self, flag: Flags) -> bool:
        """Whether ``flag`` is set."""
        return bool(self.flags & flag)


@dataclass(frozen=True, slots=True)
class ControlMessage:
    """A command from the launcher (or a drone) to the run."""

    run_id: str
    """The launch's run id."""
    command: str
    """One of :class:`Command` (decoded as a :class:`Command`, which is a str)."""
    drone_id: int = -1
    """The drone the command concerns (0..65535), -1 for all."""
    t: float = 0.0
    """Simulation time the command takes effect [s] (finite)."""
    value: float = 0.0
    """A command-specific number (finite)."""

    def __post_init__(self) -> None:
        validate_run_id(self.run_id)
        if self.command not in _COMMAND_CODES:
            raise ValueError(
                f"command: expected one of {sorted(_COMMAND_CODES)}, got {self.command!r}"
            )
        _check_int("drone_id", self.drone_id, -1, MAX_DRONE_ID)
        _check_finite("t", self.t)
        _check_finite("value", self.value)
        object.__setattr__(self, "command", Command(self.command))
        object.__setattr__(self, "drone_id", int(self.drone_id))
        object.__setattr__(self, "t", float(self.t))
        object.__setattr__(self, "value", float(self.value))


@dataclass(frozen=True)
class SteerMessage:
    """A steering setpoint for one drone, from a pilot (``swarm.link.steer``): never trusted,
    the drone checks it against its scenario (:mod:`swarm.formation.steering`)."""

    run_id: str
    """The run it steers."""
    drone_id: int
    """The drone it steers (0..65535)."""
    kind: SetpointKind
    """What the setpoint is (an int on construction is converted)."""
    value: tuple[float, float, float]
    """The setpoint, world frame: a position [m] or a velocity [m/s] (finite)."""
    seq: int = 0
    """The sender's count (u32), to tell its setpoints apart in the logs."""
    wall_s: float = 0.0
    """The sender's wall clock when sent [s] (the real-time delay is measured from it)."""

    def __post_init__(self) -> None:
        validate_run_id(self.run_id)
        _check_int("drone_id", self.drone_id, 0, MAX_DRONE_ID)
        if self.kind not in tuple(SetpointKind):
            raise ValueError(f"kind: expected one of {[int(k) for k in SetpointKind]}, "
                             f"got {self.kind!r}")
        _check_int("seq", self.seq, 0, _UINT32_MAX)
        value = tuple(float(v) for v in self.value)
        if len(value) != 3:
            raise ValueError(f"value: expected 3 numbers, got {len(value)}")
        for v in (*value, self.wall_s):
            _check_finite("value", v)
        object.__setattr__(self, "kind", SetpointKind(self.kind))
        object.__setattr__(self, "value", value)
        object.__setattr__(self, "wall_s", float(self.wall_s))


def encode_steer(msg: SteerMessage) -> bytes:
    """Serialise a steering setpoint: ``47 + len(run_id)`` bytes."""
    if not isinstance(msg, SteerMessage):
        raise ValueError(f"expected a SteerMessage, got {type(msg).__name__}")
    try:
        body = _STEER_BODY.pack(msg.drone_id, msg.kind, msg.seq, *msg.value, msg.wall_s)
    except (struct.error, TypeError) as exc:
        raise ValueError(f"invalid steer message: {exc}") from exc
    return _header(msg.run_id, MessageKind.STEER) + body


def decode_steer(data: bytes | bytearray | memoryview) -> SteerMessage:
    """Parse a steering setpoint.

    Raises:
        SchemaVersionError: the header carries another schema version.
        MessageError: anything else wrong (magic, kind, length, run id, an unknown
            setpoint kind, a non-finite number).
    """
    data = _as_bytes(data)
    kind, run_id, off = _parse_header(data)
    _check_kind(kind, MessageKind.STEER)
    _check_length(data, off + _STEER_BODY.size)
    drone_id, what, seq, x, y, z, wall = _STEER_BODY.unpack_from(data, off)
    try:
        return SteerMessage(run_id, drone_id, what, (x, y, z), seq, wall)
    except ValueError as exc:
        raise MessageError(str(exc)) from None


# Messages built without __post_init__ (fields valid by construction), arrays as views.
_new_state = StateMessage.__new__
_new_control = ControlMessage.__new__
_set = object.__setattr__
_I_DIST = STATE_DIM
_I_REF = _I_DIST + DISTURBANCE_DIM
_I_ROT = _I_REF + REFERENCE_DIM
_I_ACC = _I_ROT + ROTOR_DIM
_I_HEAD = _I_ACC + ACCELERATION_DIM
_I_WALL = _I_HEAD + HEADING_DIM


def own_state(run_id: str, drone_id: int, tick: int, t: float, state: np.ndarray,
              disturbance: np.ndarray, reference: np.ndarray, rotor_speed: np.ndarray,
              acceleration: np.ndarray, flags: int = 0, wall_s: float = 0.0,
              heading: np.ndarray | tuple[float, float] = (0.0, 0.0)) -> StateMessage:
    """A drone's own state message, built faster than by the constructor (the per-tick
    path): the arrays are copied into one read-only buffer, their shapes and the time
    checked; the integers are the caller's (out of range, the encoder refuses them).

    Raises:
        ValueError: a wrong shape or a non-finite ``t``.
    """
    floats = np.concatenate((state, disturbance, reference, rotor_speed, acceleration,
                             heading, (wall_s,)), dtype=np.float64)
    if floats.shape != (_N_FLOATS,) or np.shape(state) != (STATE_DIM,) or np.shape(
            rotor_speed) != (ROTOR_DIM,) or np.shape(reference) != (REFERENCE_DIM,) or (
            np.shape(acceleration) != (ACCELERATION_DIM,)) or (
            np.shape(heading) != (HEADING_DIM,)):
        raise ValueError(f"state, disturbance, reference, rotor_speed, acceleration, "
                         f"heading: expected {STATE_DIM}, {DISTURBANCE_DIM}, {REFERENCE_DIM}, "
                         f"{ROTOR_DIM}, {ACCELERATION_DIM} and {HEADING_DIM} floats, got "
                         f"{floats.shape[0] - 1} in all")
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"t: expected a finite number, got {t}")
    floats.flags.writeable = False
    msg = _new_state(StateMessage)
    _set(msg, "run_id", run_id)
    _set(msg, "drone_id", int(drone_id))
    _set(msg, "tick", int(tick))
    _set(msg, "t", t)
    _set(msg, "state", floats[0:_I_DIST])
    _set(msg, "disturbance", floats[_I_DIST:_I_REF])
    _set(msg, "reference", floats[_I_REF:_I_ROT])
    _set(msg, "rotor_speed", floats[_I_ROT:_I_ACC])
    _set(msg, "acceleration", floats[_I_ACC:_I_HEAD])
    _set(msg, "heading", floats[_I_HEAD:_I_WALL])
    _set(msg, "wall_s", float(wall_s))
    _set(msg, "flags", int(flags))
    return msg


def encode_state(msg: StateMessage) -> bytes:
    """Serialise a state message.

    Args:
        msg: the message.

    Returns:
        The payload, ``262 + len(run_id)`` bytes.

    Raises:
        ValueError: if a field is invalid (a message built by bypassing its constructor).
    """
    if not isinstance(msg, StateMessage):
        raise ValueError(f"expected a StateMessage, got {type(msg).__name__}")
    try:
        body = _STATE_BODY.pack(
            msg.drone_id,
            msg.flags,
            msg.tick,
            msg.t,
            *msg.state.tolist(),
            *msg.disturbance.tolist(),
            *msg.reference.tolist(),
            *msg.rotor_speed.tolist(),
            *msg.acceleration.tolist(),
            *msg.heading.tolist(),
            msg.wall_s,
        )
    except (struct.error, AttributeError, TypeError) as exc:
        raise ValueError(f"invalid state message: {exc}") from exc
    return _header(msg.run_id, MessageKind.STATE) + body


def encode_control(msg: ControlMessage) -> bytes:
    """Serialise a control message.

    Args:
        msg: the message.

    Returns:
        The payload, ``29 + len(run_id)`` bytes.

    Raises:
        ValueError: if a field is invalid.
    """
    if not isinstance(msg, ControlMessage):
        raise ValueError(f"expected a ControlMessage, got {type(msg).__name__}")
    code = _COMMAND_CODES.get(msg.command)
    if code is None:
        raise ValueError(f"command: unknown {msg.command!r}")
    try:
        body = _CONTROL_BODY.pack(code, msg.drone_id, msg.t, msg.value)
    except (struct.error, TypeError) as exc:
        raise ValueError(f"invalid control message: {exc}") from exc
    return _header(msg.run_id, MessageKind.CONTROL) + body


@dataclass(frozen=True, slots=True)
class GateMessage:
    """The launcher's gate of a cockpit launch (:mod:`swarm.link.cockpit`): the last
    exchange tick a drone may fly, and every action so far (:mod:`swarm.actions`, each
    as its JSON object) with the tick it takes effect at, always after the gate they
    were sent under. Each message says it all, so a lost or a late one costs nothing:
    a drone takes the newest (the highest ``seq``)."""

    run_id: str
    seq: int
    """Counts the launcher's gate messages (0..2^32 - 1): the newest wins."""
    gate: int
    """The last tick a drone may fly (0..2^63 - 1)."""
    actions: tuple[dict, ...] = ()
    """The actions so far, in order (:meth:`swarm.actions.Action.as_json`'s objects)."""

    def __post_init__(self) -> None:
        validate_run_id(self.run_id)
        _check_int("seq", self.seq, 0, _UINT32_MAX)
        _check_int("gate", self.gate, 0, 2**63 - 1)
        if not all(isinstance(a, dict) for a in self.actions):
            raise ValueError("actions: expected JSON objects")
        object.__setattr__(self, "actions", tuple(self.actions))


_GATE_HEAD = struct.Struct("<IQ")  # seq, gate; then the actions as one JSON array (UTF-8)


def encode_gate(msg: GateMessage) -> bytes:
    """Serialise a gate message: the head, then its actions as one strict-JSON array."""
    if not isinstance(msg, GateMessage):
        raise ValueError(f"expected a GateMessage, got {type(msg).__name__}")
    body = json.dumps(list(msg.actions), allow_nan=False, separators=(",", ":"))
    return (_header(msg.run_id, MessageKind.GATE) + _GATE_HEAD.pack(msg.seq, msg.gate)
            + body.encode())


def decode_gate(data: bytes | bytearray | memoryview) -> GateMessage:
    """Parse a gate message.

    Raises:
        SchemaVersionError: the header carries another schema version.
        MessageError: anything else wrong (magic, kind, length, run id, actions that are
            not a JSON array of objects).
    """
    data = _as_bytes(data)
    kind, run_id, off = _parse_header(data)
    _check_kind(kind, MessageKind.GATE)
    if len(data) < off + _GATE_HEAD.size:
        raise MessageError(f"gate message too short: {len(data)} bytes")
    seq, gate = _GATE_HEAD.unpack_from(data, off)
    try:
        actions = json.loads(data[off + _GATE_HEAD.size:].decode(),
                             parse_constant=_refuse_constant)
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as exc:
        raise MessageError(f"gate message: actions are not strict JSON: {exc}") from None
    if not isinstance(actions, list) or not all(isinstance(a, dict) for a in actions):
        raise MessageError("gate message: actions must be a JSON array of objects")
    try:
        return GateMessage(run_id, seq, gate, tuple(actions))
    except ValueError as exc:
        raise MessageError(str(exc)) from None


@dataclass(frozen=True, slots=True)
class LinkReport:
    """A drone's own account of its link, a few times a second (the cockpit's drone
    panel): what it sent, and for each drone it hears, how many of that drone's states
    it took and the tick of the newest it flew on."""

    run_id: str
    drone_id: int
    """The reporting drone, 0..65535."""
    tick: int
    """Its communication tick when it reported (>= 0)."""
    sent: int
    """States it published, re-sends included (0..2^32 - 1)."""
    resends: int
    """Times it re-sent its recent states (lock-step, while it waited)."""
    heard: tuple[tuple[int, int, int], ...] = ()
    """``(sender, states taken, tick of the newest flown on or -1)``, by sender; at most
    ``MAX_REPORTED`` of them."""

    def __post_init__(self) -> None:
        validate_run_id(self.run_id)
        _check_int("drone_id", self.drone_id, 0, MAX_DRONE_ID)
        _check_int("tick", self.tick, 0, _UINT32_MAX)
        _check_int("sent", self.sent, 0, _UINT32_MAX)
        _check_int("resends", self.resends, 0, _UINT32_MAX)
        heard = tuple(tuple(h) for h in self.heard)
        if len(heard) > MAX_REPORTED:
            raise ValueError(f"heard: at most {MAX_REPORTED} senders, got {len(heard)}")
        for h in heard:
            if len(h) != 3:
                raise ValueError(f"heard: expected (sender, taken, tick) triples, got {h!r}")
            _check_int("heard sender", h[0], 0, MAX_DRONE_ID)
            _check_int("heard count", h[1], 0, _UINT32_MAX)
            _check_int("heard tick", h[2], -1, _UINT32_MAX)
        object.__setattr__(self, "heard", heard)

    def age_ticks(self, sender: int) -> int | None:
        """How many ticks old the newest state of ``sender`` it flew on is, at its
        :attr:`tick` (its age of information); None: it flew on none of its."""
        for i, _n, flown in self.heard:
            if i == sender:
                return None if flown < 0 else max(self.tick - flown, 0)
        return None


MAX_REPORTED = 1024  # senders in one LinkReport (a drone that hears everyone, a big swarm)
_REPORT_HEAD = struct.Struct("<HIIIH")  # drone_id, tick, sent, resends, number heard
_REPORT_ITEM = struct.Struct("<HIq")  # sender, states taken, tick flown on (-1: none)


def encode_report(msg: LinkReport) -> bytes:
    """Serialise a link report: ``24 + len(run_id)`` bytes, and 14 per sender heard."""
    if not isinstance(msg, LinkReport):
        raise ValueError(f"expected a LinkReport, got {type(msg).__name__}")
    return (_header(msg.run_id, MessageKind.REPORT)
            + _REPORT_HEAD.pack(msg.drone_id, msg.tick, msg.sent, msg.resends, len(msg.heard))
            + b"".join(_REPORT_ITEM.pack(*h) for h in msg.heard))


def decode_report(data: bytes | bytearray | memoryview) -> LinkReport:
    """Parse a link report.

    Raises:
        SchemaVersionError: the header carries another schema version.
        MessageError: anything else wrong (magic, kind, length, run id, a field out of
            range).
    """
    data = _as_bytes(data)
    kind, run_id, off = _parse_header(data)
    _check_kind(kind, MessageKind.REPORT)
    if len(data) < off + _REPORT_HEAD.size:
        raise MessageError(f"link report too short: {len(data)} bytes")
    drone_id, tick, sent, resends, n = _REPORT_HEAD.unpack_from(data, off)
    off += _REPORT_HEAD.size
    _check_length(data, off + n * _REPORT_ITEM.size)
    heard = tuple(_REPORT_ITEM.unpack_from(data, off + k * _REPORT_ITEM.size)
                  for k in range(n))
    try:
        return LinkReport(run_id, drone_id, tick, sent, resends, heard)
    except ValueError as exc:
        raise MessageError(str(exc)) from None


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


_TICK_HEAD = struct.Struct("<QH")  # tick, number of states
_TICK_ITEM = struct.Struct("<H")  # length of one encoded state


class StateHead(NamedTuple):
    """A state message's scalars, read without decoding its arrays (:func:`peek_state`)."""

    run_id: str
    drone_id: int
    tick: int
    t: float
    flags: int


class TickEntry(NamedTuple):
    """One state inside a combined tick message (:func:`split_tick`)."""

    drone_id: int
    flags: int
    payload: bytes
    """The state's own encoding, valid for :func:`decode_state`."""


def encode_tick(run_id: str, tick: int, states: list[StateMessage]) -> bytes:
    """Serialise one communication tick's states of several drones (the star topology's
    combined message): the header, then each state's own encoding, length-prefixed."""
    for m in states:
        if m.run_id != run_id or m.tick != tick:
            raise ValueError(f"state of drone {m.drone_id} is of run {m.run_id!r} tick "
                             f"{m.tick}, not {run_id!r} tick {tick}")
    return join_tick(run_id, tick, [encode_state(m) for m in states])


def join_tick(run_id: str, tick: int, payloads: list[bytes]) -> bytes:
    """A combined tick message of state payloads as they came (a relay's path: no
    re-encoding). The caller vouches that each is a valid state of ``run_id`` and
    ``tick``, e.g. checked by :func:`peek_state`; :func:`split_tick` checks again."""
    if not 0 <= tick <= _UINT64_MAX:
        raise ValueError(f"tick: must be in 0..2^64-1, got {tick}")
    if len(payloads) > 0xFFFF:
        raise ValueError(f"a tick message holds at most 65535 states, got {len(payloads)}")
    parts = [_header(run_id, MessageKind.TICK), _TICK_HEAD.pack(tick, len(payloads))]
    for raw in payloads:
        parts += [_TICK_ITEM.pack(len(raw)), raw]
    return b"".join(parts)


def split_tick(data: bytes | bytearray | memoryview) -> tuple[str, int, list[TickEntry]]:
    """Parse a combined tick message's framing: ``(run_id, tick, entries)``.

    Every inner state is checked (header, length, run id, tick, finite t) but its arrays
    are not decoded: a drone decodes only the states it needs.

    Raises:
        MessageError: on any malformed, truncated or inconsistent payload.
    """
    data = _as_bytes(data)
    kind, run_id, off = _parse_header(data)
    _check_kind(kind, MessageKind.TICK)
    if len(data) < off + _TICK_HEAD.size:
        raise MessageError("truncated: no tick header")
    tick, count = _TICK_HEAD.unpack_from(data, off)
    off += _TICK_HEAD.size
    prefix = _header(run_id, MessageKind.STATE)
    size = len(prefix) + _STATE_BODY.size
    entries = []
    for _ in range(count):
        if len(data) < off + _TICK_ITEM.size:
            raise MessageError("truncated: a state's length is missing")
        (n,) = _TICK_ITEM.unpack_from(data, off)
        off += _TICK_ITEM.size
        if len(data) < off + n:
            raise MessageError("truncated: a state ends past the payload")
        raw = data[off:off + n]
        if n != size or not raw.startswith(prefix):  # say what is wrong with it
            _parse_state(raw)
            raise MessageError(f"inner state of another run in a message of run {run_id!r}")
        drone_id, flags, inner_tick, t = _STATE_SCALARS.unpack_from(raw, len(prefix))
        if inner_tick != tick:
            raise MessageError(f"inner state of tick {inner_tick} in a message of tick {tick}")
        if not math.isfinite(t):
            raise MessageError(f"non-finite simulation time t={t} (drone {drone_id})")
        entries.append(TickEntry(drone_id, flags, raw))
        off += n
    if off != len(data):
        raise MessageError(f"trailing bytes: {len(data) - off}")
    return run_id, tick, entries


def decode_tick(data: bytes | bytearray | memoryview) -> tuple[str, int, list[StateMessage]]:
    """Parse a combined tick message: ``(run_id, tick, states)``, every state decoded.

    Raises:
        MessageError: on any malformed, truncated or inconsistent payload.
    """
    run_id, tick, entries = split_tick(data)
    return run_id, tick, [decode_state(e.payload) for e in entries]


def encode(msg: StateMessage | ControlMessage) -> bytes:
    """Serialise either kind of message."""
    if isinstance(msg, StateMessage):
        return encode_state(msg)
    return encode_control(msg)


def _as_bytes(data: object) -> bytes:
    if isinstance(data, bytes):
        return data
    if isinstance(data, bytearray | memoryview):
        return bytes(data)
    raise MessageError(f"expected bytes, got {type(data).__name__}")


def _parse_header(data: bytes) -> tuple[int, str, int]:
    """Returns (kind, run_id, body offset)."""
    if len(data) < _HEADER.size:
        raise MessageError(f"truncated: {len(data)} bytes, a header needs {_HEADER.size}")
    magic, version, kind, n = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise MessageError(f"bad magic {magic!r} (expected {MAGIC!r}): not a swarm message")
    if version != SCHEMA_VERSION:
        raise SchemaVersionError(version)
    if not 1 <= n <= 32:
        raise MessageError(f"run id length {n} outside 1..32")
    end = _HEADER.size + n
    if len(data) < end:
        raise MessageError(f"truncated: {len(data)} bytes, the run id ends at {end}")
    return kind, _decode_run_id(data[_HEADER.size : end]), end


def _check_kind(kind: int, expected: MessageKind) -> None:
    if kind != expected:
        raise MessageError(
            f"expected a {expected.name.lower()} message (kind {int(expected)}), got kind {kind}"
        )


def _check_length(data: bytes, expected: int) -> None:
    if len(data) != expected:
        what = "truncated" if len(data) < expected else "trailing bytes"
        raise MessageError(f"wrong length ({what}): {len(data)} bytes, expected {expected}")


def _parse_state(data: bytes) -> tuple[StateHead, int]:
    """A state payload's scalars and the offset of its floats, every check made."""
    kind, run_id, off = _parse_header(data)
    _check_kind(kind, MessageKind.STATE)
    _check_length(data, off + _STATE_BODY.size)
    drone_id, flags, tick, t = _STATE_SCALARS.unpack_from(data, off)
    if not math.isfinite(t):
        raise MessageError(f"non-finite simulation time t={t}")
    return StateHead(run_id, drone_id, tick, t, flags), off + _STATE_SCALARS.size


def peek_state(data: bytes | bytearray | memoryview) -> StateHead:
    """Check a state payload as :func:`decode_state` does, reading only its scalars
    (a relay that forwards the payload needs no arrays).

    Raises:
        SchemaVersionError: the header carries another schema version.
        MessageError: anything else wrong.
    """
    return _parse_state(_as_bytes(data))[0]


def decode_state(data: bytes | bytearray | memoryview) -> StateMessage:
    """Parse a state message.

    Args:
        data: the payload.

    Returns:
        The message; its arrays are read-only float64 views of a private copy of ``data``.

    Raises:
        SchemaVersionError: the header carries another schema version.
        MessageError: anything else wrong (magic, kind, length, run id, non-finite t).
    """
    data = _as_bytes(data)
    head, off = _parse_state(data)
    floats = np.frombuffer(data, dtype="<f8", count=_N_FLOATS, offset=off)
    # Built without __post_init__: every field is valid by construction here.
    msg = _new_state(StateMessage)
    _set(msg, "run_id", head.run_id)
    _set(msg, "drone_id", head.drone_id)
    _set(msg, "tick", head.tick)
    _set(msg, "t", head.t)
    _set(msg, "state", floats[0:_I_DIST])
    _set(msg, "disturbance", floats[_I_DIST:_I_REF])
    _set(msg, "reference", floats[_I_REF:_I_ROT])
    _set(msg, "rotor_speed", floats[_I_ROT:_I_ACC])
    _set(msg, "acceleration", floats[_I_ACC:_I_HEAD])
    _set(msg, "heading", floats[_I_HEAD:_I_WALL])
    _set(msg, "wall_s", float(floats[_I_WALL]))
    _set(msg, "flags", head.flags)
    return msg


def decode_control(data: bytes | bytearray | memoryview) -> ControlMessage:
    """Parse a control message.

    Args:
        data: the payload.

    Returns:
        The message.

    Raises:
        SchemaVersionError: the header carries another schema version.
        MessageError: anything else wrong (magic, kind, length, run id, unknown command,
            drone id out of range, non-finite t or value).
    """
    data = _as_bytes(data)
    kind, run_id, off = _parse_header(data)
    _check_kind(kind, MessageKind.CONTROL)
    _check_length(data, off + _CONTROL_BODY.size)
    code, drone_id, t, value = _CONTROL_BODY.unpack_from(data, off)
    command = _COMMANDS_BY_CODE.get(code)
    if command is None:
        raise MessageError(f"unknown command code {code}")
    if not -1 <= drone_id <= MAX_DRONE_ID:
        raise MessageError(f"drone id {drone_id} outside -1..{MAX_DRONE_ID}")
    if not (math.isfinite(t) and math.isfinite(value)):
        raise MessageError(f"non-finite t={t} or value={value}")
    msg = _new_control(ControlMessage)
    _set(msg, "run_id", run_id)
    _set(msg, "command", command)
    _set(msg, "drone_id", drone_id)
    _set(msg, "t", t)
    _set(msg, "value", value)
    return msg


def decode(data: bytes | bytearray | memoryview) -> StateMessage | ControlMessage:
    """Parse a message of either kind (dispatching on the header's kind byte).

    Raises:
        MessageError: as :func:`decode_state` / :func:`decode_control`, or an unknown kind.
    """
    data = _as_bytes(data)
    kind, _, _ = _parse_header(data)
    if kind == MessageKind.STATE:
        return decode_state(data)
    if kind == MessageKind.CONTROL:
        return decode_control(data)
    raise MessageError(f"unknown message kind {kind}")
