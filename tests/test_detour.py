"""A leader off the plan: its detours (``[[leader.detour]]``) fly the same in every
engine, and the followers are never told of them.

The in-process engine (its compiled exchange loop and its Python one) and drones that
each compute their own row (:meth:`References.row`, as a drone process does, the
followers from a copy of the scenario without the ``[leader]`` table) must fly the same
numbers to the bit. Under consensus the followers go off the plan with their leader;
decentralised, they stay on it.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm.engine.logs import Logs
from swarm.engine.sim import DroneSet, _compiled_exchange, fly, simulate
from swarm.formation import detour
from swarm.formation.references import (
    B_DEVIATION,
    REF_CONSENSUS,
    REF_TRAJECTORY,
    References,
    as_told,
)
from swarm.scenario import Detour, Leader, Scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent
# Out 1 m to the side (and 0.3 m up) over 1 s from t = 0.5 s, back by 2.9 s.
DETOUR = Detour(start_s=0.5, duration_s=2.4, offset_m=(0.0, 1.0, 0.3), ramp_s=1.0)


@pytest.fixture(scope="module")
def plain() -> Scenario:
    """The triangle, 3 s: no detour."""
    return replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=3.0)


@pytest.fixture(scope="module")
def off(plain: Scenario) -> Scenario:
    """The same with the leader's detour."""
    return replace(plain, leader=Leader(detours=(DETOUR,)))


def _python_loop(s: Scenario, coupling: str) -> Logs:
    """``simulate``'s run through the Python exchange loop (an ``adjust`` hook forces it)."""
    drones, refs = DroneSet([s]), [References(s, coupling)]
    assert _compiled_exchange(drones, refs) is not None  # (the hook alone decides)
    fly(drones, refs, lambda step, mode, base: None)
    return drones.logs


def _each_on_its_own(s: Scenario, coupling: str, told: list[Scenario]) -> Logs:
    """Each drone a :class:`DroneSet` of its own that computes its own row from the
    scenario it was ``told`` (:meth:`References.row`), every ``comm_every`` ticks from
    the states all exchanged: a lock-step run without the bus."""
    n = len(s.drones)
    sets = [DroneSet([s], rows=[(0, i)]) for i in range(n)]
    refs = [References(told[i], coupling) for i in range(n)]
    step = 0
    while step < s.steps:
        k = min(s.comm_every, s.steps - step)
        kin = np.concatenate([d.exchanged() for d in sets])
        for i, (d, r) in enumerate(zip(sets, refs, strict=True)):
            traj, mode, base = r.row(i, step, k, kin, np.ones(n, dtype=bool))
            d.advance(traj[None], mode, base)
        step += k
    rows = [d.logs for d in sets]
    return Logs(t=rows[0].t, **{name: np.concatenate([getattr(q, name) for q in rows], axis=1)
                                for name in vars(rows[0]) if name != "t"})


def _same(a: Logs, b: Logs, which: slice = slice(None)) -> bool:
    """Every logged array of drones ``which`` equal to the bit."""
    return all(np.array_equal(getattr(a, k)[:, which], getattr(b, k)[:, which], equal_nan=True)
               for k in vars(a) if k != "t")


@pytest.mark.parametrize("coupling", ["consensus", "decentralised"])
def test_every_engine_flies_the_detour_to_the_same_bit(plain, off, coupling):
    fast = simulate(off, coupling=coupling).logs  # the compiled exchange loop
    slow = _python_loop(off, coupling)
    # The followers are told the scenario without the [leader] table.
    told = [off if i == off.leader_index else replace(off, leader=Leader())
            for i in range(len(off.drones))]
    alone = _each_on_its_own(off, coupling, told)
    assert np.isfinite(fast.state).all()
    assert _same(fast, slow) and _same(fast, alone)
    # The leader went off the plan; its followers went with it under consensus, and
    # stayed on the plan (to the bit) decentralised.
    was = simulate(plain, coupling=coupling).logs
    lead, followers = off.leader_index, [i for i in range(len(off.drones)) if i != off.leader_index]
    assert np.abs(fast.state[:, lead, 1] - was.state[:, lead, 1]).max() > 0.8
    if coupling == "consensus":
        assert np.abs(fast.state[:, followers, 1] - was.state[:, followers, 1]).max() > 0.8
    else:
        assert _same(fast, was, slice(1, None)) and followers == [1, 2]


def test_the_leaders_reference_is_its_plan_plus_the_detour_held_between_exchanges(plain, off):
    with_, without = (simulate(s, coupling="decentralised").logs for s in (off, plain))
    lead = off.leader_index
    step = np.arange(with_.t.size) * off.log_every  # the tick of each logged sample
    first = step - step % off.comm_every  # the tick its chunk started at
    tau = (step - first) * off.dt_s  # [s] since
    d0 = detour.evaluate(off.leader.detours, first * off.dt_s)
    held = d0[:, 0:3] + d0[:, 3:6] * tau[:, None] + 0.5 * d0[:, 6:9] * (tau * tau)[:, None]
    moved = with_.reference[:, lead] - without.reference[:, lead]
    assert np.abs(moved - held).max() <= 1e-12  # the extrapolated detour, to round-off
    # ... which is the detour itself to within the bound of holding its acceleration.
    true = detour.evaluate(off.leader.detours, with_.t)[:, 0:3]
    bound = detour.jerk_max(off.leader.detours) * ((off.comm_every - 1) * off.dt_s) ** 3 / 6
    assert 0.0 < np.abs(moved - true).max() <= bound + 1e-12
    assert np.abs(moved).max() == pytest.approx(np.linalg.norm(DETOUR.offset_m, np.inf))


@pytest.mark.parametrize(("law", "coupling"), [("pva", "consensus"), ("pv", "consensus"),
                                               ("pva", "decentralised")])
def test_the_followers_rows_never_read_the_detours(off, law, coupling):
    s = replace(off, formation=replace(off.formation, law=law))
    without = replace(s, leader=Leader())
    n, lead = len(s.drones), s.leader_index
    assert as_told(s, lead) is s
    assert all(as_told(s, i) == without for i in range(n) if i != lead)
    every, blind = References(s, coupling), References(without, coupling)
    told = [References(as_told(s, i), coupling) for i in range(n)]
    rng = np.random.default_rng(3)
    for k in range(12):
        step = 200 * k  # 0 .. 2.2 s: before, on and back from the detour
        if k == 8:  # the leader lost: its successor was never told a detour
            for r in (every, blind, *told):
                r.lose(lead)
        kin = rng.normal(size=(n, 9))
        heard = rng.random(n) > 0.2
        kin[~heard] = np.nan
        _, mode, base = every.rows(step, 20, kin, heard)
        _, mode_b, base_b = blind.rows(step, 20, kin, heard)
        for i in range(n):
            _, m_i, b_i = told[i].row(i, step, 20, kin, heard)
            assert m_i[0] == mode[i] and np.array_equal(b_i[0], base[i])
            if i != lead or k >= 8:  # everyone's row but the flying leader's
                assert mode_b[i] == mode[i] and np.array_equal(base_b[i], base[i])
        on = detour.evaluate(s.leader.detours, np.array([step * s.dt_s]))[0]
        if k < 8:
            assert mode[lead] == REF_CONSENSUS and mode_b[lead] == REF_TRAJECTORY
            assert np.array_equal(base[lead, B_DEVIATION:B_DEVIATION + on.size], on)
            assert not base[lead, B_DEVIATION + on.size:].any()
            assert np.array_equal(base[lead, :B_DEVIATION], base_b[lead, :B_DEVIATION])
            assert (np.abs(on).max() > 0) == (DETOUR.start_s < step * s.dt_s
                                              < DETOUR.start_s + DETOUR.duration_s)
    assert every.detour_flier is None and np.array_equal(every._held, blind._held,
                                                         equal_nan=True)


def test_a_detour_updates_the_references_as_often_as_the_drones_exchange(plain, off):
    for coupling in ("consensus", "decentralised"):
        assert References(off, coupling).chunk == off.comm_every
    assert References(plain, "decentralised").chunk == 1000
    solo = replace(off, drones=off.drones[:1], formation=replace(off.formation, edges=(),
                                                                  successor=-1))
    assert References(solo).chunk == solo.comm_every
    assert References(replace(solo, leader=Leader())).chunk == 1000


def test_the_environment_refuses_a_scenario_with_detours(off):
    from swarm.env.core import EnvConfig, FormationCore

    with pytest.raises(ValueError, match=r"^leader\.detour: the environment does not fly .*"
                                         r"\(triangle_wind has 1;"):
        FormationCore(off, 1, EnvConfig())
