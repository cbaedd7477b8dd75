"""Wire format: round trips, truncation, fuzzing, version and field validation."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.link.messages import (
    MAGIC,
    MAX_REPORTED,
    SCHEMA_VERSION,
    Command,
    ControlMessage,
    Flags,
    LinkReport,
    MessageError,
    SchemaVersionError,
    StateMessage,
    decode,
    decode_control,
    decode_report,
    decode_state,
    encode,
    encode_control,
    encode_report,
    encode_state,
    validate_run_id,
)

run_ids = st.from_regex(r"[A-Za-z0-9_-]{1,32}", fullmatch=True)
any_floats = st.floats(allow_nan=True, allow_infinity=True)
finite = st.floats(allow_nan=False, allow_infinity=False)


def vectors(n: int) -> st.SearchStrategy[np.ndarray]:
    return st.lists(any_floats, min_size=n, max_size=n).map(np.array)


states = st.builds(
    StateMessage,
    run_id=run_ids,
    drone_id=st.integers(0, 65535),
    tick=st.integers(0, 2**64 - 1),
    t=finite,
    state=vectors(12),
    disturbance=vectors(4),
    reference=vectors(3),
    rotor_speed=vectors(4),
    flags=st.integers(0, 2**32 - 1),
    acceleration=vectors(3),
    heading=vectors(2),
    wall_s=st.floats(allow_nan=True, allow_infinity=True),
)
controls = st.builds(
    ControlMessage,
    run_id=run_ids,
    command=st.sampled_from(list(Command)),
    drone_id=st.integers(-1, 65535),
    t=finite,
    value=finite,
)


def make_state(**overrides: object) -> StateMessage:
    fields: dict[str, object] = dict(
        run_id="run-1",
        drone_id=3,
        tick=7,
        t=0.14,
        state=np.arange(12.0),
        disturbance=np.full(4, np.nan),
        reference=[1.0, 2.0, 3.0],
        rotor_speed=np.full(4, 400.0),
        flags=Flags.LEADER | Flags.RESEND,
        acceleration=[0.5, -0.25, 9.0],
        heading=[-3.0, 0.125],
        wall_s=1.7e9,
    )
    fields.update(overrides)
    return StateMessage(**fields)  # type: ignore[arg-type]


@given(states)
def test_state_round_trip(msg: StateMessage) -> None:
    out = decode_state(encode_state(msg))
    assert out == msg
    for name in ("state", "disturbance", "reference", "rotor_speed"):
        arr = getattr(out, name)
        assert arr.dtype == np.float64
        assert arr.shape == getattr(msg, name).shape
        assert not arr.flags.writeable
        # bit-exact, NaN payloads included
        assert arr.tobytes() == getattr(msg, name).tobytes()
    assert decode(encode(msg)) == msg


@given(controls)
def test_control_round_trip(msg: ControlMessage) -> None:
    out = decode_control(encode_control(msg))
    assert out == msg
    assert isinstance(out.command, str)
    assert decode(encode(msg)) == msg


def test_state_layout_and_helpers() -> None:
    msg = make_state()
    data = encode_state(msg)
    assert data[:4] == MAGIC
    assert len(data) == 262 + len("run-1")
    out = decode_state(data)
    np.testing.assert_array_equal(out.position, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(out.velocity, [3.0, 4.0, 5.0])
    assert out.has(Flags.LEADER) and not out.has(Flags.CRASHED)
    assert decode_state(bytearray(data)) == msg
    assert decode_state(memoryview(data)) == msg


def test_control_accepts_plain_strings() -> None:
    msg = ControlMessage("run-1", "drop", drone_id=2)
    assert msg.command is Command.DROP
    assert decode_control(encode_control(msg)).command == "drop"
    with pytest.raises(ValueError, match="command"):
        ControlMessage("run-1", "abort")  # (schema 1's; removed in 2)


def test_constructor_copies_arrays() -> None:
    state = np.zeros(12)
    msg = make_state(state=state)
    state[0] = 99.0
    assert msg.state[0] == 0.0
    with pytest.raises(ValueError):
        msg.state[0] = 1.0


@settings(max_examples=30)
@given(st.one_of(states.map(encode_state), controls.map(encode_control)))
def test_every_truncation_is_rejected(data: bytes) -> None:
    dec = decode_state if data[6] == 1 else decode_control
    for n in range(len(data)):
        with pytest.raises(MessageError):
            dec(data[:n])
    with pytest.raises(MessageError, match="trailing"):
        dec(data + b"\x00")


@given(st.binary(max_size=300))
def test_random_bytes_raise_only_message_error(data: bytes) -> None:
    for dec in (decode_state, decode_control, decode):
        try:
            dec(data)
        except MessageError:
            pass


@given(states.map(encode_state), st.data())
def test_corrupted_messages_raise_only_message_error(data: bytes, draw: st.DataObject) -> None:
    i = draw.draw(st.integers(0, len(data) - 1))
    byte = draw.draw(st.integers(0, 255))
    corrupted = data[:i] + bytes([byte]) + data[i + 1 :]
    for dec in (decode_state, decode_control, decode):
        try:
            dec(corrupted)
        except MessageError:
            pass


def test_wrong_version_is_named() -> None:
    data = bytearray(encode_state(make_state()))
    struct.pack_into("<H", data, 4, SCHEMA_VERSION + 1)
    with pytest.raises(SchemaVersionError, match=rf"schema version {SCHEMA_VERSION + 1} "
                       rf"\(this build speaks {SCHEMA_VERSION}\)") as e:
        decode_state(bytes(data))
    assert e.value.version == SCHEMA_VERSION + 1
    assert isinstance(e.value, MessageError)


def test_wrong_magic_kind_and_run_id() -> None:
    data = encode_state(make_state())
    with pytest.raises(MessageError, match="bad magic"):
        decode_state(b"XXXX" + data[4:])
    with pytest.raises(MessageError, match="expected a control message"):
        decode_control(data)
    with pytest.raises(MessageError, match="expected a state message"):
        decode_state(encode_control(ControlMessage("run-1", "stop")))
    bad_run = data[:8] + b"/" + data[9:]
    with pytest.raises(MessageError, match="run id"):
        decode_state(bad_run)
    non_ascii = data[:8] + b"\xff" + data[9:]
    with pytest.raises(MessageError, match="not ascii"):
        decode_state(non_ascii)
    with pytest.raises(MessageError, match="length 0"):
        decode_state(data[:7] + b"\x00" + data[8:])
    with pytest.raises(MessageError, match="unknown message kind"):
        decode(data[:6] + b"\x09" + data[7:])
    with pytest.raises(MessageError, match="expected bytes"):
        decode_state("not bytes")  # type: ignore[arg-type]


def test_non_finite_time_and_bad_control_fields_rejected_on_decode() -> None:
    data = bytearray(encode_state(make_state()))
    off = 8 + len("run-1") + 2 + 4 + 8  # drone_id, flags, tick, then t
    struct.pack_into("<d", data, off, float("nan"))
    with pytest.raises(MessageError, match="non-finite"):
        decode_state(bytes(data))
    ctl = bytearray(encode_control(ControlMessage("run-1", "stop")))
    off = 8 + len("run-1")
    bad_code = ctl.copy()
    bad_code[off] = 200
    with pytest.raises(MessageError, match="unknown command code 200"):
        decode_control(bytes(bad_code))
    bad_id = ctl.copy()
    struct.pack_into("<i", bad_id, off + 1, -5)
    with pytest.raises(MessageError, match="drone id -5"):
        decode_control(bytes(bad_id))


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"run_id": "r" * 40}, "run id"),
        ({"run_id": "a/b"}, "run id"),
        ({"run_id": ""}, "run id"),
        ({"run_id": "é"}, "run id"),
        ({"state": np.zeros(11)}, r"state: expected shape \(12,\)"),
        ({"state": np.zeros((12, 1))}, r"state: expected shape"),
        ({"disturbance": np.zeros(3)}, "disturbance"),
        ({"reference": ["a", "b", "c"]}, "reference"),
        ({"rotor_speed": None}, "rotor_speed"),
        ({"drone_id": -1}, "drone_id"),
        ({"drone_id": 65536}, "drone_id"),
        ({"drone_id": 1.0}, "drone_id"),
        ({"tick": -1}, "tick"),
        ({"tick": True}, "tick"),
        ({"t": float("inf")}, "t: expected a finite"),
        ({"t": "0"}, "t: expected a float"),
        ({"flags": 2**32}, "flags"),
    ],
)
def test_state_rejects_invalid_fields(override: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        encode_state(make_state(**override))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"command": "launch"}, "command"),
        ({"drone_id": -2}, "drone_id"),
        ({"t": float("nan")}, "t:"),
        ({"value": float("inf")}, "value"),
        ({"run_id": "x" * 33}, "run id"),
    ],
)
def test_control_rejects_invalid_fields(kwargs: dict[str, object], match: str) -> None:
    fields: dict[str, object] = {"run_id": "run-1", "command": "stop", **kwargs}
    with pytest.raises(ValueError, match=match):
        encode_control(ControlMessage(**fields))  # type: ignore[arg-type]


def test_encode_rejects_wrong_types() -> None:
    with pytest.raises(ValueError, match="StateMessage"):
        encode_state(ControlMessage("run-1", "stop"))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="ControlMessage"):
        encode_control(make_state())  # type: ignore[arg-type]


def test_validate_run_id() -> None:
    assert validate_run_id("A-z_09") == "A-z_09"
    for bad in ("a*", "a$b", "a b", "x" * 33, 5):
        with pytest.raises(ValueError, match="run id"):
            validate_run_id(bad)  # type: ignore[arg-type]


def test_tick_message_round_trips_and_rejects_inconsistent_contents():
    from swarm.link.messages import decode_tick, encode_tick

    states = [StateMessage(run_id="r1", drone_id=i, tick=7, t=0.14, state=np.arange(12.0) + i,
                           disturbance=np.full(4, np.nan), reference=np.zeros(3),
                           rotor_speed=np.ones(4)) for i in range(3)]
    run_id, tick, back = decode_tick(encode_tick("r1", 7, states))
    assert (run_id, tick) == ("r1", 7) and back == states
    raw = encode_tick("r1", 7, states)
    for cut in range(len(raw)):
        with pytest.raises(MessageError):
            decode_tick(raw[:cut])
    with pytest.raises(ValueError, match="tick"):
        encode_tick("r1", 8, states)


@given(states.map(encode_state), st.data())
def test_peek_accepts_exactly_what_decode_accepts(data: bytes, draw: st.DataObject) -> None:
    """A relay that only peeks forwards nothing a drone would refuse to decode."""
    from swarm.link.messages import peek_state

    i = draw.draw(st.integers(0, len(data) - 1))
    corrupted = data[:i] + bytes([draw.draw(st.integers(0, 255))]) + data[i + 1:]
    for payload in (data, corrupted, data[:i]):
        try:
            msg = decode_state(payload)
        except MessageError as exc:
            with pytest.raises(type(exc)):
                peek_state(payload)
        else:
            head = peek_state(payload)
            assert (head.run_id, head.drone_id, head.tick, head.t, head.flags) == (
                msg.run_id, msg.drone_id, msg.tick, msg.t, msg.flags)


def test_split_tick_checks_every_inner_state_without_decoding_it():
    from swarm.link.messages import _TICK_HEAD, decode_tick, join_tick, split_tick

    states = [make_state(drone_id=i, flags=i) for i in range(3)]
    raw = join_tick("run-1", 7, [encode_state(m) for m in states])
    run_id, tick, entries = split_tick(raw)
    assert (run_id, tick) == ("run-1", 7)
    assert [(e.drone_id, e.flags) for e in entries] == [(0, 0), (1, 1), (2, 2)]
    assert [decode_state(e.payload) for e in entries] == states == decode_tick(raw)[2]
    # A relay could join anything: the receiver finds each inconsistency.
    bad = {
        "another run": make_state(run_id="run-2"),
        "tick 8": make_state(tick=8),
    }
    for what, inner in bad.items():
        with pytest.raises(MessageError, match=what):
            split_tick(join_tick("run-1", 7, [encode_state(states[0]), encode_state(inner)]))
    wrong_version = bytearray(encode_state(states[1]))
    wrong_version[4:6] = struct.pack("<H", SCHEMA_VERSION + 1)
    with pytest.raises(SchemaVersionError):
        split_tick(join_tick("run-1", 7, [bytes(wrong_version)]))
    with pytest.raises(MessageError, match="trailing"):
        split_tick(raw + b"\x00")
    header = raw[: raw.index(_TICK_HEAD.pack(7, 3))]
    with pytest.raises(MessageError, match="truncated"):
        split_tick(header + _TICK_HEAD.pack(7, 4) + raw[len(header) + _TICK_HEAD.size:])


def test_own_state_equals_the_checked_constructor_and_copies():
    from swarm.link.messages import own_state

    msg = make_state()
    arrays = [np.array(getattr(msg, f)) for f in ("state", "disturbance", "reference",
                                                    "rotor_speed", "acceleration")]
    fast = own_state(msg.run_id, msg.drone_id, msg.tick, msg.t, *arrays, msg.flags,
                     msg.wall_s, np.array(msg.heading))
    assert fast == msg and decode_state(encode_state(fast)) == msg
    arrays[0][0] = 99.0  # the sender's arrays move on; the message does not
    assert fast.state[0] == msg.state[0] and not fast.state.flags.writeable
    with pytest.raises(ValueError, match="floats"):
        own_state("r", 1, 0, 0.0, np.zeros(11), *arrays[1:])
    with pytest.raises(ValueError, match="finite"):
        own_state("r", 1, 0, float("nan"), *arrays)


reports = st.builds(
    LinkReport,
    run_id=run_ids,
    drone_id=st.integers(0, 65535),
    tick=st.integers(0, 2**32 - 1),
    sent=st.integers(0, 2**32 - 1),
    resends=st.integers(0, 2**32 - 1),
    heard=st.lists(st.tuples(st.integers(0, 65535), st.integers(0, 2**32 - 1),
                             st.integers(-1, 2**32 - 1)), max_size=20).map(tuple),
)


@settings(max_examples=50)
@given(reports, st.data())
def test_link_report_round_trips_and_rejects_truncation_and_corruption(
        msg: LinkReport, draw: st.DataObject) -> None:
    data = encode_report(msg)
    assert decode_report(data) == msg
    for n in range(len(data)):
        with pytest.raises(MessageError):
            decode_report(data[:n])
    with pytest.raises(MessageError, match="trailing"):
        decode_report(data + b"\x00")
    i = draw.draw(st.integers(0, len(data) - 1))
    corrupted = data[:i] + bytes([draw.draw(st.integers(0, 255))]) + data[i + 1:]
    try:
        decode_report(corrupted)
    except MessageError:
        pass


def test_link_report_checks_its_fields_and_names_the_age_of_information() -> None:
    r = LinkReport("r", 4, 100, 10, 0, ((1, 90, 97), (2, 5, -1)))
    assert r.age_ticks(1) == 3 and r.age_ticks(2) is None and r.age_ticks(9) is None
    for bad, match in (({"drone_id": 70000}, "drone_id"), ({"sent": -1}, "sent"),
                       ({"heard": ((1, 2),)}, "triples"), ({"heard": ((1, 2, -2),)}, "tick"),
                       ({"heard": ((0, 0, 0),) * (MAX_REPORTED + 1)}, "at most")):
        with pytest.raises(ValueError, match=match):
            LinkReport(**{"run_id": "r", "drone_id": 4, "tick": 1, "sent": 0, "resends": 0,
                          **bad})
    with pytest.raises(MessageError, match="kind"):
        decode_report(encode_control(ControlMessage("r", Command.STOP)))
