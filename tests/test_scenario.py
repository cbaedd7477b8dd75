"""Scenario files: loading, round trips, and errors that name the file and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarm.scenario import (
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
    ("[vehicle]\nmass_kg = -0.2\n", r"vehicle\.mass_kg: must be > 0"),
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



# ------------------------------------------------------------------- the named drones

NAMED = MINIMAL + """
[disturbance]
enabled = true
drones = [0, 2]
[plant]
payload_kg = 0.05
drones = [1]
"""


def test_named_drones_load_and_round_trip():
    s = parse_scenario(NAMED, "t.toml")
    assert s.disturbance.drones == (0, 2) and s.plant.drones == (1,)
    assert [s.disturbance.covers(i) for i in (0, 1, 2)] == [True, False, True]
    assert [s.plant.covers(i) for i in (0, 1, 2)] == [False, True, False]
    assert parse_scenario(scenario_to_toml(s), "again") == s
    # Without the key: the disturbance and plant for every drone.
    plain = parse_scenario(MINIMAL, "t.toml")
    assert all(plain.disturbance.covers(i) and plain.plant.covers(i) for i in (0, 1, 2))


@pytest.mark.parametrize(("old", "new", "match"), [
    ("drones = [0, 2]", "drones = [0, 7]",
     r"^t\.toml: disturbance\.drones\[1\]: 7 is not a drone id \[0, 1, 2\]$"),
    ("drones = [0, 2]", "drones = [2, 2]", r"^t\.toml: disturbance\.drones\[1\]: duplicate id 2$"),
    ("drones = [1]", "drones = [3]", r"^t\.toml: plant\.drones\[0\]: 3 is not a drone id"),
    ("drones = [1]", "drones = [-1]", r"^t\.toml: plant\.drones\[0\]: -1 is outside \[0, 65535\]"),
])
def test_drone_list_errors_name_the_key(old, new, match):
    assert old in NAMED
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(NAMED.replace(old, new, 1), "t.toml")
