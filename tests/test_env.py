"""formation_v0 and its batched form: PettingZoo's own suites, observations inside their
spaces, determinism, termination, and the zero correction flying ``swarm run``."""

from __future__ import annotations

import dataclasses
import time
import urllib.request
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)

from swarm.engine.sim import simulate
from swarm.env import formation_v0
from swarm.env.core import decision_ticks
from swarm.model.wind import GustConfig, WindField
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
SHORT = dataclasses.replace(TRIANGLE, duration_s=2.0)  # 100 decisions
SHORT_AGENTS = [f"drone_{d.id}" for d in SHORT.drones]


@contextmanager
def strict() -> Iterator[None]:
    """Warnings are errors, except PettingZoo's documented infinite-bound ones (ours
    are all finite, so none is expected)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=r".*infinity.*")
        yield


class _Module:
    """``formation_v0`` on the short scenario, as max_cycles_test takes a module."""

    @staticmethod
    def parallel_env(**kw: object) -> formation_v0.FormationParallelEnv:
        return formation_v0.parallel_env(scenario=SHORT, **kw)

    @staticmethod
    def env(**kw: object) -> object:
        return formation_v0.env(scenario=SHORT, **kw)


@pytest.mark.parametrize("mode", ["reference", "attitude", "rotor"])
def test_parallel_api(mode: str) -> None:
    with strict():
        parallel_api_test(formation_v0.parallel_env(scenario=SHORT, action_mode=mode),
                          num_cycles=200)


def test_aec_api() -> None:
    with strict():
        api_test(formation_v0.env(scenario=SHORT, observe_disturbance=True,
                                  observe_wind=True), num_cycles=200)


def test_seeds() -> None:
    with strict():
        seed_test(lambda: formation_v0.env(scenario=SHORT, action_mode="attitude"),
                  num_cycles=50)
        parallel_seed_test(lambda: formation_v0.parallel_env(scenario=SHORT), num_cycles=50)


def test_max_cycles() -> None:
    with strict():
        max_cycles_test(_Module)


def test_render() -> None:
    with strict():
        render_test(lambda render_mode=None: formation_v0.env(scenario=SHORT,
                                                              render_mode=render_mode))
    e = formation_v0.parallel_env(scenario=SHORT, render_mode="rgb_array")
    e.reset(seed=1)
    frame = e.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert (frame != 255).any()  # something is drawn


@pytest.mark.network  # render_mode="human" serves the view on a viser server
def test_human_mode_serves_the_live_view() -> None:
    """``"human"`` starts the viser view at the first render, on 127.0.0.1: it serves
    the page, its frame is the environment's (the formation error as the environment
    measures a follower's, the collided drones lost), it paces decisions to real time,
    and a new episode starts its history afresh."""
    drones = list(SHORT.drones)
    drones[2] = dataclasses.replace(drones[2], initial_position_m=(4.7, 0.45, 0.0))
    e = formation_v0.parallel_env(scenario=dataclasses.replace(SHORT, drones=tuple(drones)),
                                  render_mode="human")
    try:
        e.reset(seed=2)
        assert e.view_url is None  # nothing served before the first render
        zero = np.zeros(3, np.float32)
        *_, info = e.step({a: zero for a in e.agents})  # drones 1 and 2 collide
        t0 = time.monotonic()
        for _ in range(25):
            *_, info = e.step({a: zero for a in e.agents})
        wall = time.monotonic() - t0
        assert wall >= 25 * 0.02 * 0.95  # paced to the simulation's clock
        url = e.view_url
        assert url is not None and url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url, timeout=30) as reply:
            assert b"<html" in reply.read().lower()
        source = e._viewer.source
        frame = source.frame()
        assert frame.t == pytest.approx(26 * 0.02) and frame.drone_ids.tolist() == [0, 1, 2]
        np.testing.assert_array_equal(frame.state[0], e.core.x[0, 0])
        assert frame.leader == 0 and frame.alive.tolist() == [True, False, False]
        assert frame.formation[0] == 0.0
        assert np.isnan(frame.formation[1:]).all()  # lost drones have none
        assert [ev.kind for ev in source.events()] == ["drone_lost", "drone_lost"]
        e.reset(seed=3)
        assert source.frame() is None and source.events() == []
        e.step({a: zero for a in e.agents})
        assert source.frame().t == pytest.approx(0.02) and len(source.events()) == 2
        assert e._viewer.view.step_errors == 0
    finally:
        e.close()
    assert e.view_url is None
    e = formation_v0.parallel_env(scenario=SHORT, render_mode="human")
    try:
        e.reset(seed=3)
        for _ in range(3):
            *_, info = e.step({a: zero for a in e.agents})
        frame = e._viewer.source.frame()
        assert frame.alive.all()
        np.testing.assert_allclose(frame.formation[1:],
                                   [info[a]["formation_error_m"] for a in SHORT_AGENTS[1:]],
                                   rtol=1e-9)
    finally:
        e.close()


def test_state() -> None:
    with strict():
        state_test(formation_v0.env(scenario=SHORT),
                   formation_v0.parallel_env(scenario=SHORT), num_cycles=20)
    e = formation_v0.parallel_env(scenario=SHORT)
    e.reset(seed=0)
    assert e.state().shape == e.state_space.shape and e.state() in e.state_space


def test_spaces_are_cached_and_documented_sizes() -> None:
    e = formation_v0.parallel_env(scenario=SHORT, observe_disturbance=True,
                                  observe_wind=True)
    a = e.possible_agents[0]
    assert e.observation_space(a) is e.observation_space(a)
    assert e.action_space(a) is e.action_space(a)
    assert e.possible_agents == ["drone_0", "drone_1", "drone_2"]
    assert e.observation_space(a).shape == (17 + 7 * 2 + 7 + 3,)
    assert e.state_space.shape == (17 * 3 + 1,)


def test_decision_rate_must_divide_the_physics_rate() -> None:
    assert decision_ticks(TRIANGLE, 50.0) == 20
    with pytest.raises(ValueError, match=r"decision_hz: must divide the physics rate 1000"):
        formation_v0.parallel_env(scenario=SHORT, decision_hz=30.0)
    with pytest.raises(TypeError, match=r"unknown option\(s\) \['decison_hz'\]"):
        formation_v0.parallel_env(scenario=SHORT, decison_hz=30.0)


@pytest.mark.slow  # a soak: 10 000 decisions per mode (8-15 s each)
@pytest.mark.parametrize("mode", ["reference", "attitude", "rotor"])
def test_every_observation_inside_its_space(mode: str) -> None:
    """10 000 random decisions (resetting whenever an episode ends), with every optional
    part on: each observation and state lies in its space, and is finite."""
    e = formation_v0.parallel_env(scenario=SHORT, action_mode=mode, max_cycles=100,
                                  observe_disturbance=True, observe_wind=True)
    space = e.observation_space("drone_0")
    e.action_space("drone_0").seed(5)
    obs, _ = e.reset(seed=5)
    seen, ends = 0, 0
    while seen < 10_000:
        for o in obs.values():
            assert o.dtype == np.float32 and o in space, o
        assert e.state() in e.state_space
        if not e.agents:
            obs, _ = e.reset()
            ends += 1
            continue
        obs, *_ = e.step({a: e.action_space(a).sample() for a in e.agents})
        seen += 1
    assert ends >= 1


def test_determinism_over_1000_steps() -> None:
    def episode() -> list[np.ndarray]:
        e = formation_v0.parallel_env(scenario=TRIANGLE, max_cycles=1000,
                                      observe_disturbance=True)
        rng = np.random.default_rng(3)
        obs, _ = e.reset(seed=11)
        out = []
        while e.agents:
            obs, rew, *_ = e.step({a: rng.uniform(-1, 1, 3) for a in e.agents})
            out.append(np.concatenate([*obs.values(), list(rew.values())]))
        return out

    a, b = episode(), episode()
    assert len(a) == 1000
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_a_zero_correction_flies_swarm_run() -> None:
    """The zero policy in "reference" mode reproduces ``simulate`` (``swarm run``) on the
    same scenario and seed, over 20 s of the circle through the gust at 20 s."""
    s = dataclasses.replace(TRIANGLE, duration_s=22.0)
    run = simulate(s)
    e = formation_v0.parallel_env(scenario=s)
    e.reset()  # (the scenario's own seed)
    every = decision_ticks(s, 50.0) // s.log_every  # log rows per decision
    worst = 0.0
    for k in range(1, e.max_cycles + 1):
        e.step({a: np.zeros(3, np.float32) for a in e.agents})
        if k * every < run.logs.state.shape[0]:
            ref = run.logs.state[k * every, :, 0:3]
            worst = max(worst, float(np.abs(e.core.x[0, :, 0:3] - ref).max()))
    assert worst < 1e-9, worst
    assert e.max_cycles == 1100


def test_a_gust_for_the_leader_alone_blows_in_its_wind_only() -> None:
    """A gust over the whole triangle that names the leader: the env still flies swarm
    run, and the leader's wind is the field's with the gust, the followers' the field's
    without it."""
    lead = SHORT.leader_index
    gust = GustConfig(start_s=0.5, origin_m=SHORT.drones[lead].initial_position_m,
                      speed_mps=5.0, amplitude_mps=5.0, direction=(0.0, 1.0, 0.0),
                      half_length_m=30.0, drones=(SHORT.formation.leader,))
    s = dataclasses.replace(SHORT, wind=dataclasses.replace(SHORT.wind, gusts=(gust,)))
    e = formation_v0.parallel_env(scenario=s)
    e.reset()
    run, every = simulate(s), decision_ticks(s, 50.0) // s.log_every
    for k in range(1, e.max_cycles):
        e.step({a: np.zeros(3, np.float32) for a in e.agents})
        assert np.abs(e.core.x[0, :, 0:3] - run.logs.state[k * every, :, 0:3]).max() < 1e-9
    t, pos = e.core.drones.step * s.dt_s, e.core.x[0, :, 0:3]
    with_it = WindField(s.wind, s.seed).velocity(t, pos)
    without = WindField(SHORT.wind, s.seed).velocity(t, pos)
    assert (np.abs(with_it - without).max(axis=1) > 0.5).all()  # (it is over every drone)
    got = e.core._wind()[0]
    assert np.array_equal(got[lead], with_it[lead])
    others = [i for i in range(len(s.drones)) if i != lead]
    assert np.array_equal(got[others], without[others])


def test_termination_on_a_collision() -> None:
    """Two drones started 0.3 m apart (under two arm lengths, 0.4 m) both end at the
    first decision; the third flies on."""
    drones = list(SHORT.drones)
    drones[2] = dataclasses.replace(drones[2], initial_position_m=(4.7, 0.45, 0.0))
    e = formation_v0.parallel_env(scenario=dataclasses.replace(SHORT, drones=tuple(drones)))
    e.reset(seed=0)
    _, rew, term, _, info = e.step({a: np.zeros(3, np.float32) for a in e.agents})
    assert term == {"drone_0": False, "drone_1": True, "drone_2": True}
    assert info["drone_1"]["terminated_by"] == "collision"
    assert e.agents == ["drone_0"]
    assert rew["drone_1"] < -5.0  # the termination penalty
    _, _, term, _, _ = e.step({"drone_0": np.zeros(3, np.float32)})
    assert list(term) == ["drone_0"]


def test_infos_say_how_close_the_nearest_other_drone_is() -> None:
    e = formation_v0.parallel_env(scenario=SHORT)
    e.reset(seed=0)
    for _ in range(3):
        *_, info = e.step({a: np.zeros(3, np.float32) for a in e.agents})
    pos = e.core.x[0, :, 0:3]
    for i, a in enumerate(SHORT_AGENTS):
        others = [np.linalg.norm(pos[i] - pos[j]) for j in range(3) if j != i]
        assert info[a]["closest_m"] == pytest.approx(min(others), rel=1e-12)


def test_a_terminated_agent_earns_nothing_in_the_batch() -> None:
    """The batched form keeps a terminated agent's rows: its reward and shared part are
    0 from the decision after it ended (the live ones share only among themselves)."""
    from swarm.env.vector import FormationVectorEnv

    drones = list(SHORT.drones)
    drones[2] = dataclasses.replace(drones[2], initial_position_m=(4.7, 0.45, 0.0))
    v = FormationVectorEnv(2, scenario=dataclasses.replace(SHORT, drones=tuple(drones)))
    v.reset(seed=0)
    zero = np.zeros((2, 3, 3), np.float32)
    _, rew, term, _, info = v.step(zero)
    assert term[:, 1:].all() and (rew[:, 1:] < -5.0).all()  # the penalty, once
    _, rew, _, _, info = v.step(zero)
    assert (rew[:, 1:] == 0.0).all() and (info["reward_shared"][:, 1:] == 0.0).all()
    np.testing.assert_array_equal(info["reward_shared"][:, 0], info["reward_own"][:, 0])


def test_termination_on_divergence() -> None:
    """Rotors at full speed: the drones climb out of the volume (or the envelope) and
    end; none comes back."""
    e = formation_v0.parallel_env(scenario=SHORT, action_mode="rotor")
    e.reset(seed=0)
    ended: dict[str, str] = {}
    for _ in range(100):
        if not e.agents:
            break
        _, _, term, _, info = e.step({a: np.ones(4, np.float32) for a in e.agents})
        for a, t in term.items():
            assert a not in ended
            if t:
                ended[a] = info[a]["terminated_by"]
    assert set(ended) == {"drone_0", "drone_1", "drone_2"}
    assert set(ended.values()) <= {"volume", "crash: it ran away (speed)"}


def test_divergence_through_the_engine_envelope() -> None:
    """A tight speed limit in the envelope: the engine's crash terminates the agent."""
    s = dataclasses.replace(SHORT, envelope=dataclasses.replace(SHORT.envelope,
                                                                speed_max_mps=2.0))
    e = formation_v0.parallel_env(scenario=s, action_mode="rotor")
    e.reset(seed=0)
    for _ in range(50):
        _, _, term, _, info = e.step({a: np.ones(4, np.float32) for a in e.agents})
        if any(term.values()):
            break
    a = next(a for a, t in term.items() if t)
    assert info[a]["terminated_by"] == "crash: it ran away (speed)"


def test_a_batch_is_its_copies() -> None:
    """Copy b of the batched form flies what a single env with seed + b flies."""
    from swarm.env.vector import FormationVectorEnv

    v = FormationVectorEnv(3, scenario=SHORT, max_cycles=60)
    obs, _ = v.reset(seed=4)
    singles = [formation_v0.parallel_env(scenario=SHORT, max_cycles=60) for _ in range(3)]
    firsts = [e.reset(seed=4 + b)[0] for b, e in enumerate(singles)]
    for b in range(3):
        assert np.array_equal(obs[b], np.stack(list(firsts[b].values())))
    rng = np.random.default_rng(0)
    for _ in range(60):
        a = rng.uniform(-1, 1, (3, 3, 3)).astype(np.float32)
        obs, rew, term, trunc, _ = v.step(a)
        for b, e in enumerate(singles):
            o, r, *_ = e.step({g: a[b, i] for i, g in enumerate(e.possible_agents)})
            assert np.allclose(obs[b], np.stack(list(o.values())), rtol=0, atol=1e-6)
            assert np.allclose(rew[b], list(r.values()), rtol=0, atol=1e-9)
    assert trunc.all() and not term.any()
    again, *_ = v.step(np.zeros((3, 3, 3), np.float32))  # next-step autoreset
    assert again[0, 0, 16] == 0.0  # progress restarts


def test_a_copy_that_loses_drones_leaves_the_others_as_they_were() -> None:
    """The copies share one graph until a drone is lost; losing one (a collision in copy
    1, its followers steered into each other) changes that copy's graph alone."""
    from swarm.env.vector import FormationVectorEnv

    v = FormationVectorEnv(3, scenario=SHORT, max_cycles=90)
    v.reset(seed=8)
    singles = [formation_v0.parallel_env(scenario=SHORT, max_cycles=90) for _ in range(3)]
    for b, e in enumerate(singles):
        e.reset(seed=8 + b)
    a = np.zeros((3, 3, 3), np.float32)
    a[1, 1, 1], a[1, 2, 1] = -1.0, 1.0  # copy 1: drone_1 (y +0.75) and drone_2 cross
    ended = np.zeros((3, 3), bool)
    for _ in range(89):  # (they meet about decision 72)
        obs, _, term, _, _ = v.step(a)
        ended |= term
        for b in (0, 2):
            o, *_ = singles[b].step({g: a[b, i] for i, g in enumerate(SHORT_AGENTS)})
            assert np.array_equal(obs[b], np.stack(list(o.values())))
    assert ended[1, 1:].all() and not ended[0].any() and not ended[2].any()


def test_evaluate_prints_the_table(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from swarm.env.evaluate import main

    path = str(ROOT / "scenarios" / "triangle_wind.toml")
    assert main([path, "--policy", "decentralised_pd", "--episodes", "2",
                 "--max-cycles", "20", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["policy"] == "decentralised_pd" and row["decisions"] == 20
    assert row["formation_error_m"]["mean"] > 0 and row["collisions"]["mean"] == 0
    assert main([path, "--episodes", "2", "--max-cycles", "20"]) == 0
    assert "formation_error_m" in capsys.readouterr().out


def _policy_crossing(safety: str) -> tuple[float, int, list[dict]]:
    """Two drones 1.2 m apart on x, each told by its policy to go 1 m past the other (so
    their references cross head-on, one side of the other just off the line): the
    closest they came [m], the decisions at which the filter changed a command, the
    infos."""
    base = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    drones = (dataclasses.replace(base.drones[0], initial_position_m=(0.0, 0.0, 0.0),
                                  offset_m=(0.0, 0.0, 0.0)),
              dataclasses.replace(base.drones[1], initial_position_m=(1.2, 0.05, 0.0),
                                  offset_m=(1.2, 0.05, 0.0)))
    s = dataclasses.replace(
        base, duration_s=8.0, drones=drones, wind=dataclasses.replace(
            base.wind, mean_speed_mps=0.0, turbulence="none", gusts=()),
        formation=dataclasses.replace(base.formation, edges=((drones[1].id, drones[0].id),),
                                      pinned=(), min_separation_m=0.5))
    e = formation_v0.parallel_env(scenario=s, safety=safety)
    e.reset(seed=0)
    push = {"drone_0": np.array([1.0, 0.0, 0.0], np.float32),
            "drone_1": np.array([-1.0, 0.0, 0.0], np.float32)}
    closest, fired, infos = np.inf, 0, []
    while e.agents:
        *_, info = e.step({a: push[a] for a in e.agents})
        infos.append(info)
        closest = min(closest, *(i["closest_m"] for i in info.values()))
        fired += any(i["filtered"] for i in info.values())
    return closest, fired, infos


def test_the_safety_option_keeps_a_policy_s_drones_apart() -> None:
    bare, fired_bare, infos = _policy_crossing("none")
    # the policy alone drives them together: they collide (two arm lengths, 0.4 m)
    assert bare < 0.5 - 0.02 and fired_bare == 0
    assert "collision" in {i.get("terminated_by") for info in infos for i in info.values()}
    safe, fired, infos = _policy_crossing("cbf")
    assert safe >= 0.5 - 0.02 and fired > 0
    assert "collision" not in {i.get("terminated_by") for info in infos for i in info.values()}


def test_the_safety_option_needs_the_reference_mode() -> None:
    with pytest.raises(ValueError, match="safety: the filter acts on a reference's command"):
        formation_v0.parallel_env(scenario=SHORT, safety="cbf", action_mode="attitude")
    with pytest.raises(ValueError, match="safety: expected one of"):
        formation_v0.parallel_env(scenario=SHORT, safety="maybe")
