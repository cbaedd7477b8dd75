"""Scenario files: loading, round trips, and errors that name the file and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarm import cli
from swarm.scenario import (
    Detour,
    Leader,
    ScenarioError,
    ScenarioWarning,
    load_scenario,
    parse_scenario,
    scenario_to_toml,
)

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))

MINIMAL = """
name = "t"
duration_s = 1.0
[[drone]]
id = 0
[[drone]]
id = 1
offset_m = [1.0, 0.0, 0.0]
[[drone]]
id = 2
offset_m = [0.0, 1.0, 0.0]
[formation]
leader = 0
edges = [[1, 0], [2, 1]]
"""


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_shipped_scenario_loads_and_round_trips(path):
    s = load_scenario(path)
    assert parse_scenario(scenario_to_toml(s), "again") == s


def test_paper_step_has_the_papers_values():
    s = load_scenario(ROOT / "scenarios" / "paper_step.toml")
    assert s.vehicle.mass_kg == 0.2 and s.vehicle.inertia_kg_m2 == (1.25e-3,) * 3
    assert s.controller.ladrc.theta.omega_o == 90.0 and s.controller.ladrc.z.omega_c == 2.99
    assert s.drones[0].initial_position_m == (2.0, 1.0, 0.0)
    assert s.disturbance.enabled and s.disturbance.start_s == 5.0
    assert s.steps == 20000


def test_errors_name_file_and_key():
    text = MINIMAL.replace("offset_m = [0.0, 1.0, 0.0]", "offset_m = [0.0, 1.0]")
    with pytest.raises(ScenarioError,
                       match=r"t\.toml: drone\[2\]\.offset_m: expected 3 numbers, got 2"):
        parse_scenario(text, "t.toml")
    with pytest.raises(ScenarioError, match=r"t\.toml: vehicle\.mass: unknown key"):
        parse_scenario(MINIMAL + "[vehicle]\nmass = 1\n", "t.toml")


@pytest.mark.parametrize(("extra", "match"), [
    ("[vehicle]\nmass_kg = -0.2\n", r"vehicle\.mass_kg: -0.2 is outside \[0.01, 50\] kg"),
    ("[vehicle]\nmass_kg = \"heavy\"\n", r"vehicle\.mass_kg: expected a number, got str"),
    ("[controller]\nkind = \"lqr\"\n", r"controller\.kind: expected one of"),
    ("[controller.ladrc.theta]\nomega_c = 30.0\n", r"controller\.ladrc\.theta\.omega_o: "
                                                   r"required key is missing"),
    ("[wind]\nshear = \"cubic\"\n", r"wind\.shear"),
    ("[disturbance]\nunit = \"newton\"\n", r"disturbance\.unit"),
])
def test_bad_values_name_the_key(extra, match):
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(MINIMAL + extra, "t.toml")


def test_graph_errors_name_the_key():
    with pytest.raises(ScenarioError, match=r"formation\.edges\[1\]: 7 is not a drone id"):
        parse_scenario(MINIMAL.replace("[2, 1]", "[2, 7]"), "t.toml")
    with pytest.raises(ScenarioError, match=r"drone\[1\]\.id: duplicate id 0"):
        parse_scenario(MINIMAL.replace("id = 1", "id = 0"), "t.toml")
    with pytest.raises(ScenarioError, match=r"formation\.leader"):
        parse_scenario(MINIMAL.replace("leader = 0", "leader = 9"), "t.toml")


def test_controller_bandwidth_above_observer_warns_with_file_and_key():
    text = MINIMAL + "[controller.ladrc.theta]\nomega_c = 100.0\nomega_o = 90.0\n"
    with pytest.warns(ScenarioWarning, match=r"t\.toml: omega_c"):
        parse_scenario(text, "t.toml")


def test_missing_file_and_bad_toml_are_clear(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match=r"bad\.toml: not valid TOML"):
        load_scenario(bad)


def test_rates_must_divide_the_step_rate():
    with pytest.raises(ScenarioError, match=r"t\.toml: comm_hz: must divide"):
        parse_scenario(MINIMAL.replace('name = "t"', 'name = "t"\ncomm_hz = 30.0'), "t.toml")


# ------------------------------------------- the leader's detours, the named drones

DETOURS = MINIMAL + """
[[leader.detour]]
start_s = 0.2
duration_s = 0.5
offset_m = [0.0, 2.0, 1.0]
ramp_s = 0.25
[[leader.detour]]
start_s = 0.4
duration_s = 0.4
offset_m = [-1.0, 0.0, 0.0]
ramp_s = 0.1
[disturbance]
enabled = true
drones = [0, 2]
[plant]
payload_kg = 0.05
drones = [1]
"""


def test_detours_and_named_drones_load_and_round_trip():
    s = parse_scenario(DETOURS, "t.toml")
    assert s.leader == Leader(detours=(
        Detour(start_s=0.2, duration_s=0.5, offset_m=(0.0, 2.0, 1.0), ramp_s=0.25),
        Detour(start_s=0.4, duration_s=0.4, offset_m=(-1.0, 0.0, 0.0), ramp_s=0.1)))
    assert s.disturbance.drones == (0, 2) and s.plant.drones == (1,)
    assert [s.disturbance.covers(i) for i in (0, 1, 2)] == [True, False, True]
    assert [s.plant.covers(i) for i in (0, 1, 2)] == [False, True, False]
    text = scenario_to_toml(s)
    assert "[[leader.detour]]" in text and parse_scenario(text, "again") == s
    # Without the tables: no detours, and the disturbance and plant for every drone.
    plain = parse_scenario(MINIMAL, "t.toml")
    assert plain.leader == Leader() and plain.leader.detours == ()
    assert all(plain.disturbance.covers(i) and plain.plant.covers(i) for i in (0, 1, 2))
    assert parse_scenario(scenario_to_toml(plain), "again") == plain


@pytest.mark.parametrize(("old", "new", "match"), [
    ("ramp_s = 0.25", "ramp_s = 0.3",
     r"^t\.toml: leader\.detour\[0\]\.ramp_s: going out and back \(2 x 0\.3 s\) takes "
     r"longer than duration_s \(0\.5 s\)$"),
    ("ramp_s = 0.1", "ramp_s = 0.0", r"^t\.toml: leader\.detour\[1\]\.ramp_s: must be > 0"),
    ("duration_s = 0.4", "duration_s = -0.4",
     r"^t\.toml: leader\.detour\[1\]\.duration_s: must be > 0"),
    ("start_s = 0.2", "start_s = -0.2",
     r"^t\.toml: leader\.detour\[0\]\.start_s: -0\.2 is outside \[0, 604800\] s$"),
    ("offset_m = [0.0, 2.0, 1.0]", "offset_m = [0.0, 2.0]",
     r"^t\.toml: leader\.detour\[0\]\.offset_m: expected 3 numbers, got 2$"),
    ("offset_m = [0.0, 2.0, 1.0]", "offset_m = [0.0, 2e5, 1.0]",
     r"^t\.toml: leader\.detour\[0\]\.offset_m\[1\]: 200000 is outside"),
    ("ramp_s = 0.25\n", "", r"^t\.toml: leader\.detour\[0\]\.ramp_s: required key is missing$"),
    ("[[leader.detour]]\nstart_s = 0.4", "[[leader.detour]]\nstart_s = 0.4\nspeed = 1",
     r"^t\.toml: leader\.detour\[1\]\.speed: unknown key"),
    ("drones = [0, 2]", "drones = [0, 7]",
     r"^t\.toml: disturbance\.drones\[1\]: 7 is not a drone id \[0, 1, 2\]$"),
    ("drones = [0, 2]", "drones = [2, 2]", r"^t\.toml: disturbance\.drones\[1\]: duplicate id 2$"),
    ("drones = [1]", "drones = [3]", r"^t\.toml: plant\.drones\[0\]: 3 is not a drone id"),
    ("drones = [1]", "drones = [-1]", r"^t\.toml: plant\.drones\[0\]: -1 is outside \[0, 65535\]"),
])
def test_detour_and_drone_list_errors_name_the_key(old, new, match):
    assert old in DETOURS
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(DETOURS.replace(old, new, 1), "t.toml")


def test_swarm_check_validates_the_detours(tmp_path, capsys):
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    good.write_text(DETOURS)
    bad.write_text(DETOURS.replace("ramp_s = 0.25", "ramp_s = 0.3", 1))
    assert cli.main(["check", str(good)]) == 0
    assert "[[leader.detour]]" in capsys.readouterr().out
    assert cli.main(["check", str(bad)]) == 2
    assert capsys.readouterr().err.startswith(f"swarm: {bad}: leader.detour[0].ramp_s: ")
