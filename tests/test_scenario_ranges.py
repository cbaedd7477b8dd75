"""Plausibility ranges: every numeric key has one, a value outside is refused naming the
file, the key and the range, and no mutation of a shipped scenario ends in a traceback."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
import tomllib
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm import cli
from swarm.model.dynamics import Vehicle
from swarm.model.wind import GustConfig, WindConfig
from swarm.ranges import RANGE, UNIT, check_ranges, fmt, spec
from swarm.scenario import (
    MAX_DRONE_STEPS,
    Detour,
    Disturbance,
    DroneSpec,
    Formation,
    Plant,
    Scenario,
    ScenarioError,
    Trajectory,
    load_scenario,
    parse_scenario,
)

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
# The dataclasses whose every number has a range (ControllerConfig's parts and the
# envelope have none yet: docs/scenarios.md shows what they lack).
RANGED = (Scenario, DroneSpec, Trajectory, Disturbance, Formation, Vehicle, WindConfig,
          GustConfig, Detour, Plant)
# What the tables with required keys need to be built with their defaults.
REQUIRED = {GustConfig: {"start_s": 0.0}, DroneSpec: {"id": 0},
            Detour: {"start_s": 0.0, "duration_s": 1.0, "offset_m": (0.0, 0.0, 0.0),
                     "ramp_s": 0.5}}
TRIANGLE = (ROOT / "scenarios" / "triangle_wind.toml").read_text()


def _docs_module(name: str):
    spec_ = importlib.util.spec_from_file_location(name, ROOT / "docs" / f"{name}.py")
    module = importlib.util.module_from_spec(spec_)
    sys.modules[name] = module  # dataclasses look their module up while being built
    spec_.loader.exec_module(module)
    return module


mutants = _docs_module("mutate_scenarios")


def _numbers_in(tp) -> bool:
    """Whether type ``tp`` holds numbers (a number, an optional one, tuples of them)."""
    if tp in (int, float):
        return True
    args = [a for a in typing.get_args(tp) if a is not type(None) and a is not Ellipsis]
    return bool(args) and all(_numbers_in(a) for a in args)


# ------------------------------------------------------------------- the ranges as data


@pytest.mark.parametrize("cls", RANGED, ids=lambda c: c.__name__)
def test_every_numeric_key_has_a_range_a_unit_and_a_meaning(cls):
    hints = typing.get_type_hints(cls)
    numeric = [f for f in dataclasses.fields(cls) if _numbers_in(hints[f.name])]
    assert numeric, cls
    for f in numeric:
        assert RANGE in f.metadata, f"{cls.__name__}.{f.name} has no range"
        lo, hi = f.metadata[RANGE]
        assert lo < hi and abs(lo) < float("inf") and abs(hi) < float("inf"), f.name
        assert UNIT in f.metadata and f.metadata["doc"], f.name


@pytest.mark.parametrize("cls", RANGED[1:], ids=lambda c: c.__name__)
def test_the_defaults_lie_inside_their_ranges(cls):
    default = cls(**REQUIRED.get(cls, {}))
    check_ranges(default)  # raises if not


def test_check_ranges_names_the_element_and_refuses_nan():
    @dataclasses.dataclass(frozen=True)
    class Probe:
        v: tuple[float, float] = spec((0.0, 0.0), lo=-1.0, hi=1.0, unit="m", doc="probe")

    check_ranges(Probe((1.0, -1.0)))  # closed range: the bounds are in
    with pytest.raises(ValueError, match=r"^v\[1\]: 2 is outside \[-1, 1\] m$"):
        check_ranges(Probe((0.0, 2.0)))
    with pytest.raises(ValueError, match=r"^v\[0\]: nan is outside"):
        check_ranges(Probe((float("nan"), 0.0)))


def test_numbers_are_written_as_a_person_writes_them():
    assert [fmt(x) for x in (1e9, 1e-300, 0.01, 5.0, 604800.0, 1.5e9, 10**400, -3)] == [
        "1e9", "1e-300", "0.01", "5", "604800", "1.5e9", "1e400", "-3"]


# ------------------------------------------------- what the outside probe found, refused


def _with(old: str, new: str) -> str:
    assert old in TRIANGLE, old
    return TRIANGLE.replace(old, new, 1)


VEHICLE = "[vehicle]\nquadratic_drag_area_m2 = 0.015"


@pytest.mark.parametrize(("text", "message"), [
    (_with(VEHICLE, VEHICLE + "\narm_m = 1e9"), "vehicle.arm_m: 1e9 is outside [0.01, 5] m"),
    (_with(VEHICLE, VEHICLE + "\ndrag = [0.01, 0.01, 0.01, 1e300, 0.01, 0.01]"),
     "vehicle.drag[3]: 1e300 is outside [0, 10] N s/m"),
    (_with(VEHICLE, VEHICLE + "\nmass_kg = 1e9"), "vehicle.mass_kg: 1e9 is outside [0.01, 50] kg"),
    (_with("w20_mps = 6.0", "w20_mps = 5e6"), "wind.w20_mps: 5e6 is outside [0, 50] m/s"),
    (_with("initial_position_m = [6.0, 0.0, 0.0]", "initial_position_m = [6.0, 4.6e18, 0.0]"),
     "drone[0].initial_position_m[1]: 4.6e18 is outside [-100000, 100000] m"),
    (_with("log_hz = 100.0", "log_hz = 1e-300"), "log_hz: 1e-300 is outside [1e-6, 100000] Hz"),
    (_with("amplitude_mps = 3.2", "amplitude_mps = 1e300"),
     "wind.gusts[0].amplitude_mps: 1e300 is outside [0, 50] m/s"),
    (_with("radius_m = 6.0", "radius_m = 1e-300"),
     "trajectory.radius_m: 1e-300 is outside [0.01, 10000] m"),
    (_with("seed = 7", "seed = -1"), "seed: -1 is outside [0, 9223372036854775807]"),
    (_with("id = 2", "id = 70000"), "drone[2].id: 70000 is outside [0, 65535]"),
    (_with("edges = [[1, 0], [2, 0], [1, 2], [2, 1]]", "edges = [[1, 0], [2, 0], [1, 2], [2, -1]]"),
     "formation.edges[3][1]: -1 is outside [0, 65535]"),
])
def test_an_implausible_value_is_refused_naming_file_key_and_range(text, message):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text, "bad.toml")
    assert str(err.value) == f"bad.toml: {message}"


def test_python_construction_is_held_to_the_same_ranges():
    with pytest.raises(ValueError, match=r"^arm_m: 1e9 is outside \[0\.01, 5\] m$"):
        Vehicle(arm_m=1e9)
    with pytest.raises(ValueError, match=r"^gusts\[0\]\.half_length_m: 1e6 is outside"):
        WindConfig(gusts=({"start_s": 0.0, "half_length_m": 1e6},))
    # A sign is a range's lower bound: one check, one message.
    with pytest.raises(ValueError, match=r"^mass_kg: 0 is outside \[0\.01, 50\] kg$"):
        Vehicle(mass_kg=0.0)
    with pytest.raises(ValueError, match=r"^mass_kg: expected a number, got 'heavy'$"):
        Vehicle(mass_kg="heavy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^shear: expected one of 'none', 'power', 'log', "):
        WindConfig(shear="cubic")  # type: ignore[arg-type]


@pytest.mark.parametrize(("old", "new", "message"), [
    ("log_hz = 100.0", "log_hz = 2000.0",
     "log_hz: 2000 Hz is faster than the step rate 1000 Hz (1/dt_s)"),
    ("comm_hz = 50.0", "comm_hz = 1e4",
     "comm_hz: 10000 Hz is faster than the step rate 1000 Hz (1/dt_s)"),
    ("log_hz = 100.0", "log_hz = 0.01",
     "duration_s: 60 s is shorter than one log period (100 s); lengthen it or raise log_hz"),
    ("duration_s = 60.0", "duration_s = 0.01",
     "duration_s: 0.01 s is shorter than one communication period (0.02 s); lengthen it or "
     "raise comm_hz"),
    ("duration_s = 60.0\ndt_s = 0.001", "duration_s = 600000.0\ndt_s = 0.0001",
     "duration_s: 6000000000 steps x 3 drones is more than 1e9 drone-steps; shorten "
     "duration_s or raise dt_s"),
    ("duration_s = 60.0\ndt_s = 0.001\nlog_hz = 100.0", "duration_s = 86400.0\ndt_s = 0.001\n"
     "log_hz = 1000.0", "log_hz: 86400001 logged samples x 3 drones is more than 2e7 (about "
                        "5 GB of logs); lower log_hz or shorten duration_s"),
])
def test_rates_fit_the_step_the_duration_and_memory(old, new, message):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(_with(old, new), "t.toml")
    assert str(err.value) == f"t.toml: {message}"


def test_one_log_period_and_one_exchange_are_enough():
    s = parse_scenario(_with("duration_s = 60.0", "duration_s = 0.02"), "t.toml")
    assert s.steps == s.comm_every == 20 and s.steps >= s.log_every == 10
    assert s.steps * len(s.drones) <= MAX_DRONE_STEPS


def test_a_400_digit_integer_and_a_duplicate_key_are_clean_errors():
    with pytest.raises(ScenarioError, match=r"^t\.toml: duration_s: expected a finite number, "
                                            r"got an integer of 401 digits$"):
        parse_scenario(_with("duration_s = 60.0", "duration_s = 1" + "0" * 400), "t.toml")
    with pytest.raises(ScenarioError, match=r"^t\.toml: not valid TOML: Cannot overwrite a value "
                                            r".*: 'seed = 7'$"):
        parse_scenario(_with("seed = 7", "seed = 7\nseed = 7"), "t.toml")


# ------------------------------------------------------------------------ swarm check


def test_check_prints_the_scenario_in_full_then_one_ok_line(capsys):
    path = str(ROOT / "scenarios" / "triangle_wind.toml")
    assert cli.main(["check", path]) == 0
    out = capsys.readouterr().out
    body, last = out.rstrip("\n").rsplit("\n", 1)
    assert last == (f"{path}: ok (3 drones, 60 s, dt 0.001 s (60000 steps), log 100 Hz, "
                    "comm 50 Hz, ladrc, circle)")
    # Every default explicit: the printed TOML is the same scenario, keys the file leaves out
    # included.
    assert parse_scenario(body, "printed") == load_scenario(path)
    assert "mass_kg = 0.2" in body and "n_modes = 64" in body


def test_check_json_is_one_object(capsys):
    path = str(ROOT / "scenarios" / "paper_step.toml")
    assert cli.main(["check", path, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["summary"].startswith("1 drone, 20 s")
    assert report["config"]["vehicle"]["mass_kg"] == 0.2


def test_check_of_a_bad_file_is_one_line_on_stderr_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(_with(VEHICLE, VEHICLE + "\narm_m = 1e9"))
    assert cli.main(["check", str(bad)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"swarm: {bad}: vehicle.arm_m: 1e9 is outside [0.01, 5] m\n"


# ------------------------------------------------------------------- docs/scenarios.md


def test_docs_scenarios_md_is_what_the_generator_writes():
    gen = _docs_module("scenario_keys")
    assert (ROOT / "docs" / "scenarios.md").read_text() == gen.render(), (
        "docs/scenarios.md is stale: run python docs/scenario_keys.py --write")


def test_docs_list_every_key_with_its_range():
    text = _docs_module("scenario_keys").render()
    for row in ("| `vehicle.mass_kg` | float | kg | 0.2 | [0.01, 50] |",
                "| `wind.gusts[].amplitude_mps` | float | m/s | 3 | [0, 50] |",
                "| `drone[].offset_m` | [float, float, float] | m | [0, 0, 0] | [-10000, 10000] |",
                "| `leader.detour[].ramp_s` | float | s | required | [0, 604800] |",
                "| `disturbance.drones` | [int, ...] |  | [] | [0, 65535] |",
                "| `plant.drones` | [int, ...] |  | [] | [0, 65535] |",
                "| `duration_s` | float | s | required | [1e-5, 604800] |"):
        assert row in text, row


# ----------------------------------------------------------------------- the mutants


def test_the_mutation_tool_writes_toml_that_reads_back():
    for path in SCENARIOS:
        data = tomllib.loads(path.read_text())
        assert tomllib.loads(mutants.dump(data)) == data, path.name


def test_key_paths_are_recognised():
    for good in ("vehicle.mass_kg", "drone[2].offset_m[1]", "wind.gusts[0].amplitude_mps",
                 "controller.ladrc.z.omega_c", "formation.edges[3]", "drone"):
        assert mutants.is_key_path(good), good
    for bad in ("top level", "vehicle.mass", "mass_kg", "vehicle.mass_kg.x", ""):
        assert not mutants.is_key_path(bad), bad


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(SCENARIOS), op=st.sampled_from(mutants.OPS),
       pick=st.integers(0, 10**6))
def test_a_mutant_is_refused_naming_its_key_or_flies_or_says_it_diverged(path, op, pick):
    m = mutants.mutate(path, op, pick)
    verdict = mutants.judge(m)
    assert verdict.kind in mutants.GOOD, f"{m.base} {m.op} {m.key}: {verdict.detail}"
    if verdict.kind == "refused":
        assert verdict.detail.startswith(f"{m.source}: ")
