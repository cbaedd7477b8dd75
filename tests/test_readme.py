"""The figures of the README and the site's pages are what the commands print, and say
what they claim."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from docs_scripts import readme_blocks

from swarm.analysis.compare_kinds import RECOVERY_BANDS_M

ROOT = Path(__file__).resolve().parent.parent
# A generated table's figure may differ from the README's by one unit in its last printed
# digit (another CPU or BLAS rounding the same run differently), no more: TOL units.
TOL = 1.1


def _rows(table: str, labels: int) -> dict[tuple[str, ...], list[str]]:
    """A Markdown table's rows by their first ``labels`` cells."""
    out = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        out[tuple(cells[:labels])] = cells[labels:]
    return out


# The tables that fly every shipped formation, the chain and Table 5's kinds anew (20 to
# 30 s each here) are long runs: CI checks them, the fast loop leaves them out.
LONG_RUNS = pytest.mark.slow


@pytest.fixture(scope="module")
def generated():
    gen = readme_blocks.load("formation_table")
    reps = gen.reports()
    return gen, reps, gen.table(reps)


def _assert_the_readme_shows(name: str, table: str, labels: int = 2) -> None:
    """The pages' block ``name`` is ``table`` to the printed digits (see TOL); its rows
    are named by their first ``labels`` cells."""
    block = readme_blocks.shown(name)
    assert block, f"no page has the generated {name!r} block"
    ours, theirs = _rows(table, labels), _rows(block, labels)
    assert ours.keys() == theirs.keys()
    for key, cells in ours.items():
        for got, shown in zip(cells, theirs[key], strict=True):
            if got == "-" or shown == "-":
                assert got == shown, key
                continue
            digits = len(shown.split(".")[1]) if "." in shown else 0  # (a count: whole)
            assert abs(float(got) - float(shown)) <= TOL * 10.0**-digits, (key, got, shown)


@LONG_RUNS
def test_the_readme_formation_table_is_the_generated_one(generated):
    gen, _, table = generated
    _assert_the_readme_shows(gen.BLOCK, table)


@LONG_RUNS
def test_consensus_ladrc_beats_decentralised_pd_on_every_formation(generated):
    _, reps, _ = generated
    for name, by_law in reps.items():
        ours, theirs = by_law["pva"]["consensus_ladrc"], by_law["pva"]["decentralised_pd"]
        assert ours["rms_formation_error_m"] < theirs["rms_formation_error_m"], name
        assert ours["max_formation_error_m"] < theirs["max_formation_error_m"], name


@LONG_RUNS
def test_a_twelve_row_v_holds_together_under_pva_and_not_under_pv(generated):
    _, reps, _ = generated
    v24 = reps["v24_lemniscate"]
    drones = v24["pva"]["consensus_ladrc"]["drones"]
    assert max(d["max_formation_error_m"] or 0.0 for d in drones.values()) < 0.5
    assert v24["pv"]["consensus_ladrc"]["max_formation_error_m"] > 1.0


@LONG_RUNS
def test_what_the_readme_says_of_the_two_by_two_design_holds(generated):
    _, reps, _ = generated
    for name, by_law in reps.items():
        rep = by_law["pva"]
        rms = {ctrl: rep[ctrl]["rms_formation_error_m"] for ctrl in
               ("consensus_ladrc", "decentralised_ladrc", "consensus_pd", "decentralised_pd")}
        ratio = rms["consensus_ladrc"] / rms["decentralised_ladrc"]
        assert 0.8 < ratio < 1.2, (name, ratio)
        assert (ratio > 1.0) == (name != "v24_lemniscate"), (name, ratio)
        assert rms["consensus_pd"] > rms["decentralised_pd"], name
        assert rep["consensus_ladrc"]["saturation_after_start_s"] == 0.0, name
        assert rep["consensus_pd"]["saturation_after_start_s"] > 0.1, name
        others = ("consensus_ladrc", "decentralised_ladrc", "decentralised_pd")
        assert max(rep[c]["saturation_after_start_s"] for c in others) < 0.1, name


@LONG_RUNS
def test_along_the_chain_pva_errors_grow_slowly_and_pv_ones_fast(generated):
    _, reps, _ = generated
    for law, low, high in (("pva", 0.0, 3.0), ("pv", 10.0, float("inf"))):
        by_hop = reps["chain12_corners"][law]["consensus_ladrc"]["max_formation_error_by_hop_m"]
        ratio = by_hop["11"] / by_hop["1"]
        assert low < ratio < high, (law, ratio)


@pytest.fixture(scope="module")
def floor():
    gen = readme_blocks.load("string_floor")
    got, seeds = gen.rows(), gen.seed_rows()
    return (gen, {(air, law): m for air, law, m in got}, gen.table(got), seeds,
            gen.seeds_table(seeds))


@LONG_RUNS
def test_the_readme_string_floor_tables_are_the_generated_ones(floor):
    gen, _, table, _, seeds = floor
    _assert_the_readme_shows(gen.BLOCK, table)
    _assert_the_readme_shows(gen.SEEDS_BLOCK, seeds, labels=1)


@LONG_RUNS
def test_what_the_readme_says_of_the_string_floor_holds(floor):
    gen, rows, _, seeds, _ = floor
    wind, calm = "the scenario's", "calm"
    gains = {law: m["string_gain"] for (air, law), m in rows.items() if air == wind}
    assert min(gains.values()) > 1.0  # none reaches 1
    for law in (gen.HEARING_THE_LEADER, "decentralised LADRC", "decentralised PD",
                "relay (experiment)"):
        assert abs(gains[law] - gains["pva"]) < 0.1, law  # the air's, not the law's
    for seed, pva, hearing, air in seeds:
        assert min(pva, hearing, air) > 1.0, seed
        assert abs(pva - hearing) < 0.15, seed
    growth = {key: gen.growth_per_hop_m(m) for key, m in rows.items()}
    assert growth[(calm, "pva, exchanges at 250 Hz")] < growth[(calm, "pva")] / 4
    assert growth[(calm, "pva, exchanges at 1000 Hz")] <= growth[(calm, "pva, exchanges at 250 Hz")]
    first = {key: gen.by_hop(m)[1][0] for key, m in rows.items()}
    assert first[(calm, "pva")] < first[(wind, "pva")] / 10
    for air in (wind, calm):
        assert growth[(air, "pv")] > 100 * growth[(air, "pva")], air
    for law in ("decentralised LADRC", "decentralised PD"):
        assert first[(calm, law)] < gen.ROUND_OFF_M, law


# ------------------------------------------------------------ the controllers' section


@pytest.fixture(scope="module")
def table5():
    gen = readme_blocks.load("table5")
    reps = gen.reports()
    return gen, reps, gen.tables(reps)


def _cells(table: str) -> dict[str, list[str]]:
    out = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        out[cells[0]] = [x.strip() for c in cells[1:] for x in c.split("/")]
    return out


@LONG_RUNS
def test_the_readme_controller_tables_are_the_generated_ones(table5):
    gen, _, blocks = table5
    assert readme_blocks.shown(gen.USER_BLOCK) == blocks[gen.USER_BLOCK]
    for name, table in blocks.items():
        if name == gen.USER_BLOCK:
            continue
        shown = readme_blocks.shown(name)
        assert shown, f"no page has the generated block {name}"
        ours, theirs = _cells(table), _cells(shown)
        assert ours.keys() == theirs.keys(), name
        for key, cells in ours.items():
            for got, seen in zip(cells, theirs[key], strict=True):
                if "." not in seen or not seen.replace(".", "").isdigit():
                    assert got == seen, (name, key, got, seen)
                    continue
                digits = len(seen.split(".")[1])
                assert abs(float(got) - float(seen)) <= 1.1 * 10 ** -digits, (name, key)


@LONG_RUNS
def test_what_the_readme_says_of_the_controllers_holds(table5):
    _, reps, _ = table5
    step, tri, load = reps["paper_step"], reps["triangle_wind"], reps["payload_hover"]
    observers = ("ladrc", "adaptive_ladrc", "scheduled_ladrc", "mpc")
    for k in step["kinds"]:
        assert step[k]["overshoot_pct"] < 0.5, k
        worst, nominal = step[k]["robust_worst_rejection_rms_m"], step[k]["rejection_rms_m"]
        if k in observers:
            assert worst <= 1.05 * nominal, k
        else:
            assert worst >= 1.1 * nominal, k
    for k in ("ladrc", "adaptive_ladrc", "scheduled_ladrc", "smc", "backstepping"):
        assert 2.5 <= step[k]["settling_s"] <= 3.5, k
    assert step["pd"]["settling_s"] is None
    assert step["mpc"]["settling_s"] > step["ladrc"]["settling_s"]
    for k in ("smc", "backstepping"):
        assert tri[k]["rejection_rms_m"] > 3 * tri["ladrc"]["rejection_rms_m"], k
        assert tri[k]["chattering"] > tri["ladrc"]["chattering"], k
    assert tri["pd"]["chattering"] > tri["ladrc"]["chattering"]
    assert step["smc"]["chattering"] < step["ladrc"]["chattering"]
    fixed, adaptive = load["ladrc"]["payload"], load["adaptive_ladrc"]["payload"]
    coarse, fine = (str(b) for b in RECOVERY_BANDS_M)
    # Adaptation: back within 5 mm sooner, within 2 cm later (the text's reading).
    assert adaptive["recovery_s"][fine] < fixed["recovery_s"][fine] - 0.5
    assert adaptive["recovery_s"][coarse] > fixed["recovery_s"][coarse]
    for k in load["kinds"][3:]:  # the faster rates: a lower peak, slower returns
        assert load[k]["payload"]["max_m"] < adaptive["max_m"], k
        for b in (coarse, fine):
            assert load[k]["payload"]["recovery_s"][b] >= adaptive["recovery_s"][b], k
    assert set(load["pd"]["payload"]["recovery_s"].values()) == {None}


# -------------------------------------------------------------- the environment's section


def test_the_readmes_rollout_runs_as_it_stands():
    block = readme_blocks.shown("env-rollout")
    assert block and block.startswith("```python\n") and block.endswith("\n```")
    code = block[len("```python\n"):-len("\n```")]
    assert len(code.splitlines()) == 5
    assert (ROOT / "examples" / "random_rollout.py").read_text() == code + "\n"
    scope: dict = {}
    exec(compile(code, "env-rollout", "exec"), scope)  # (our own page's lines)
    assert scope["env"].agents == []  # it ran to the end of its episode


def test_the_readme_env_table_is_the_generated_one():
    gen = readme_blocks.load("env_table")
    ours = gen.table(gen.rows())
    shown = readme_blocks.shown(gen.BLOCK)
    assert shown, "no page has the generated env table"
    for got, seen in zip(ours.splitlines(), shown.splitlines(), strict=True):
        a = [c.strip() for c in got.strip("|").split("|")]
        b = [c.strip() for c in seen.strip("|").split("|")]
        assert a[0] == b[0]
        for x, y in zip(a[1:], b[1:], strict=True):
            if "±" not in y:
                assert x == y
                continue
            for u, v in zip(x.split("±"), y.split("±"), strict=True):
                digits = len(v.strip().split(".")[1])
                assert abs(float(u) - float(v)) <= 1.1 * 10 ** -digits, (a[0], x, y)


def test_the_readme_first_run_figures_are_the_measured_ones():
    gen = readme_blocks.load("first_run")
    measured = readme_blocks.measured(gen.MEASURED)  # strict JSON: no NaN or Infinity
    assert readme_blocks.shown(gen.BLOCK) == gen.block(measured)
    assert all(measured[case]["status"] == "completed" for case in ("quiet", "busy", "warm"))


def test_the_readme_fast_loop_figure_is_the_measured_one():
    gen = readme_blocks.load("fast_tier")
    measured = readme_blocks.measured(gen.MEASURED)  # strict JSON: no NaN or Infinity
    assert readme_blocks.shown(gen.BLOCK) == gen.block(measured)
    assert measured["returncode"] == 0 and measured["failed"] == 0
    assert measured["wall_s"] < 180.0  # the "under 3 minutes"


@pytest.fixture(scope="module")
def off_plan():
    gen = readme_blocks.load("leader_table")
    reps = gen.reports()
    return gen, reps, gen.table(reps)


def test_the_readme_leader_table_is_the_generated_one(off_plan):
    gen, _, table = off_plan
    _assert_the_readme_shows(gen.BLOCK, table)


# What the README says of each: consensus-LADRC's RMS and max error are at most these
# fractions of decentralised LADRC's and decentralised PD's.
OFF_PLAN_SHARE = {
    "leader_detour": {"rms_formation_error_m": 0.25, "max_formation_error_m": 0.25},
    "leader_pushed": {"rms_formation_error_m": 0.25, "max_formation_error_m": 0.25}}


def test_consensus_ladrc_takes_the_formation_where_the_leader_goes(off_plan):
    gen, reps, _ = off_plan
    assert set(OFF_PLAN_SHARE) == set(gen.SCENARIOS)
    for name, shares in OFF_PLAN_SHARE.items():
        rep = reps[name]
        ours = rep["consensus_ladrc"]
        for key, share in shares.items():
            for other in ("decentralised_ladrc", "decentralised_pd"):
                assert ours[key] < share * rep[other][key], (name, key, other)
            assert ours[key] < rep["consensus_pd"][key], (name, key)
    ours = reps["leader_detour"]["consensus_ladrc"]["rms_formation_error_m"]
    on_plan = reps["leader_detour" + gen.ON_PLAN]["consensus_ladrc"]["rms_formation_error_m"]
    assert ours <= 2.0 * on_plan


@pytest.fixture(scope="module")
def pushed():
    gen = readme_blocks.load("leader_push")
    got = gen.rows()
    return gen, got, gen.table(got)


def test_the_readme_leader_push_table_is_the_generated_one(pushed):
    gen, _, table = pushed
    _assert_the_readme_shows(gen.BLOCK, table, labels=1)


def test_consensus_pays_once_the_push_is_past_what_the_leader_takes_back(pushed):
    gen, got, _ = pushed
    from swarm.scenario import load_scenario

    s = load_scenario(ROOT / "scenarios" / f"{gen.SCENARIO}.toml")
    tilt_limited = s.vehicle.gravity_mps2 * math.tan(math.radians(
        s.controller.position.tilt_max_deg))
    assert round(tilt_limited, 1) == 5.7  # "about 5.7 m/s^2"
    assert s.disturbance.scale in [r["scale"] for r in got]  # "the shipped scenario"
    below = [r for r in got if r["peak_mps2"] < tilt_limited]
    past = [r for r in got if r["peak_mps2"] > tilt_limited]
    assert below and past
    for r in below:  # the leader's loops take it back; consensus buys little
        assert r["departure_m"] < 1.0
        assert r["rms"]["consensus_ladrc"] > 0.5 * r["rms"]["decentralised_ladrc"]
    for r in past:  # metres off the plan; only consensus goes with it
        assert r["departure_m"] > 2.0
        for other in ("decentralised_ladrc", "decentralised_pd"):
            assert r["rms"]["consensus_ladrc"] < 0.3 * r["rms"][other]
    assert all(r["rms"]["consensus_pd"] > r["rms"]["decentralised_pd"] for r in got)


@pytest.fixture(scope="module")
def harder():
    gen = readme_blocks.load("leader_accel")
    got = gen.rows()
    return gen, got, gen.table(got)


def test_the_readme_leader_acceleration_table_is_the_generated_one(harder):
    gen, _, table = harder
    _assert_the_readme_shows(gen.BLOCK, table, labels=1)


def test_consensus_ladrc_is_the_tightest_however_hard_the_leader_is_flown(harder):
    _, got, _ = harder
    assert [a for a, _ in got] == sorted(a for a, _ in got)
    for _, rms in got:
        assert rms["consensus_ladrc"] < rms["consensus_pd"] < rms["decentralised_pd"]
        assert rms["consensus_ladrc"] < 0.04
    from swarm.scenario import load_scenario  # "the 30 deg tilt limit gives about 5.7 m/s^2"

    s = load_scenario(ROOT / "scenarios" / "leader_detour.toml")
    tilt = s.controller.position.tilt_max_deg
    assert tilt == 30.0
    assert round(s.vehicle.gravity_mps2 * math.tan(math.radians(tilt)), 1) == 5.7
    assert max(a for a, _ in got) > 5.7


@pytest.fixture(scope="module")
def safety_runs():
    gen = readme_blocks.load("safety_table")
    reps = gen.reports()
    return gen, reps, gen.table(reps)


def test_the_readme_safety_table_is_the_generated_one(safety_runs):
    gen, _, table = safety_runs
    _assert_the_readme_shows(gen.BLOCK, table)


def test_what_the_readme_says_of_the_safety_filter(safety_runs):
    # "within centimetres" without it; "no pair closer than min_separation_m less 2 cm"
    # with it, on both scenarios.
    gen, reps, _ = safety_runs
    assert reps["reconfigure_swap", "none"]["swarm"]["min_separation_m"] < 0.1
    for name in gen.SCENARIOS:
        assert reps[name, "cbf"]["swarm"]["min_separation_m"] >= 0.5 - 0.02
        assert reps[name, "cbf"]["safety"]["changed"] > 0
        assert "safety" not in reps[name, "none"]
