"""``formation_v0``: a PettingZoo environment of quadrotor formation flight over the
project's own physics, shared wind field and flight controllers.

``parallel_env(**options)`` is the native (parallel) form, ``env(**options)`` the AEC
form (:func:`pettingzoo.utils.conversions.parallel_to_aec`, out-of-bounds actions
clipped, order enforced), ``raw_env(**options)`` the AEC form without the wrappers.
Agents are ``drone_<id>`` in the scenario's order. The options are those of
:class:`swarm.env.core.EnvConfig` plus ``scenario`` (a path, a shipped
scenario's name or a :class:`~swarm.scenario.Scenario`; default ``triangle_wind``) and
``render_mode``.

Time. Physics at the scenario's rate (``1/dt_s``, 1 kHz by default); one decision every
``1/decision_hz`` (default 50 Hz, which must divide the physics rate: a ValueError
otherwise). An episode is ``max_cycles`` decisions (default: the scenario's duration);
then every live agent is truncated.

Actions (``Box``, float32; out-of-range values are clipped):

- ``"reference"``: ``(3,)`` in [-1, 1], a world-frame correction ``a * max_correction_m``
  [m] added to the drone's formation reference (its consensus reference, the leader's
  slot on the plan), which the scenario's ``controller.kind`` cascade flies. ``0``
  flies exactly what ``swarm run`` flies.
- ``"attitude"``: ``(4,)`` in [-1, 1]: collective thrust ``u1 = m g (1 + a0)`` [N] and the
  pitch, roll targets ``a1, a2 * tilt_max`` (the controller's ``position.tilt_max_deg``)
  and the yaw target ``a3 * pi`` [rad], flown by the kind's inner loops
  (``CMD_ATTITUDE``).
- ``"rotor"``: ``(4,)`` in [0, 1], rotor speeds ``a * rotor_speed_max_rad_s`` [rad/s], no
  controller at all (``CMD_ROTORS``).

Observation of one agent (``Box``, float32; every value is clipped into the bounds, and a
non-finite value becomes 0; the bounds are physical, so clipping binds only on a
terminal observation). With ``lo, hi`` the volume (below), ``ext = hi - lo``, ``span``
the formation offsets' extent per axis, ``v`` the envelope's ``speed_max_mps`` and ``w``
its ``rate_max_rad_s``:

====  ==========================================  =========  =======================
 idx  what                                        unit       bounds
====  ==========================================  =========  =======================
 0-2  position x, y, z (world, z up)              m          [lo, hi]
 3-5  velocity                                    m/s        [-v, v]
 6-7  pitch theta, roll phi                       rad        +- tilt_limit_deg
 8-9  sin psi, cos psi (yaw)                      1          [-1, 1]
10-12 body rates p, q, r                          rad/s      [-w, w]
13-15 own formation error                         m          +- (ext + span)
 16   progress: decisions so far / max_cycles     1          [0, 1]
 +7k  per neighbour slot, nearest first: its      m, m/s, 1  +- ext, +- 2 v, [0, 1]
      position and velocity relative to the
      agent's, and 1 (zeros and 0 when empty)
 +7   ``observe_disturbance``: the LESO's z3 of   m/s^2,     +- 100 (clipped)
      the z, theta, phi, psi channels and of the  rad/s^2
      x, y position observers; 1 if they exist
      and are finite (else zeros and 0)
 +3   ``observe_wind``: air velocity at the drone m/s        +- 60 (clipped)
====  ==========================================  =========  =======================

The formation error of a follower is its distance vector from its slot relative to the
current leader's actual position (as :func:`swarm.analysis.report.formation_errors` measures it);
the leader's is its error from its own slot on the plan (so that it, too, has something
to track). Neighbours are the agent's talkers and listeners in the scenario's graph, up
to ``k_neighbours`` (default ``min(6, N - 1)``), or, with ``comm_radius_m``, any live
drone within that radius.

The volume is the box of every slot of the plan over the episode and of the starts,
grown by ``volume_margin_m`` (and not below the ground, if the scenario has one).

State (``state()``, ``state_space``), for a centralised critic: per drone, in the
scenario's order, indices 0-15 of its observation and an alive flag (17 each), then the
progress.

Reward of agent ``i``, each decision::

    own_i    = -(formation_weight * |e_i| + separation_weight * sum_j max(0, 1 - d_ij / min_sep)
                 + effort_weight * mean((a_i - a_neutral)^2) + termination_penalty * [i ends now])
    shared   = mean of own_j over the agents alive at the decision's start
    reward_i = local_ratio * own_i + (1 - local_ratio) * shared

with ``a_neutral`` the action that asks for nothing (no correction; hover thrust and
level; the hover rotor speed). ``infos[agent]`` holds each part: ``formation_error_m``,
``separation_penalty``, ``effort``, ``reward_own``, ``reward_shared``, ``closest_m`` (the
distance to the nearest other live drone after the decision [m], inf with none),
``filtered`` (whether the safety filter, option ``safety = "cbf"``, changed the drone's
command during the decision) and ``terminated_by``.

Termination (the agent never comes back; its drone is halted and leaves the graph, whose
leader-loss policy then applies): the engine's flight envelope (``crash: <why>``: the
ground, a flip, runaway speed or distance, a non-finite state), ``collision`` (two live
drones closer than ``collision_distance_m``, default two arm lengths: both end),
``tilt`` (beyond ``tilt_limit_deg``), ``volume`` (leaving the volume).

Rendering: ``render_mode="rgb_array"`` returns the top view (:mod:`swarm.env.render`);
``"human"`` shows the first copy in the project's live web view (:mod:`swarm.env.viewer`)
from the first render, served on ``view_host`` (default 127.0.0.1: this machine only) and
``view_port`` (default 0: any free port; the address is printed and in ``view_url``),
and paces the decisions to real time.

Wind: the scenario's shared field. ``reset(seed=s)`` draws it with seed ``s`` (the first
reset without a seed keeps the scenario's own, so the default episode is ``swarm run``'s;
a later one without a seed draws the next from the last seed). Two resets with one seed
give identical episodes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from swarm.env.core import EnvConfig, FormationCore
from swarm.env.render import top_view
from swarm.scenario import Scenario, load_scenario

DEFAULT_SCENARIO = "triangle_wind"  # a shipped scenario, found from any folder
RENDER_FPS = 25


def scenario_of(scenario: str | Path | Scenario | None) -> Scenario:
    """A scenario from a path, a shipped scenario's name, a :class:`Scenario` or None
    (the default)."""
    if isinstance(scenario, Scenario):
        return scenario
    return load_scenario(DEFAULT_SCENARIO if scenario is None else scenario)


def config_of(options: dict[str, Any]) -> EnvConfig:
    """An :class:`EnvConfig` from keyword options; a TypeError names an unknown one."""
    known = {f.name for f in dataclasses.fields(EnvConfig)}
    bad = sorted(set(options) - known)
    if bad:
        raise TypeError(f"formation_v0: unknown option(s) {bad}; expected some of "
                        f"{sorted(known | {'scenario', 'render_mode', 'view_host', 'view_port'})}")
    return EnvConfig(**options)


class FormationParallelEnv(ParallelEnv):
    """The parallel form; see the module docstring."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "formation_v0", "render_modes": ["rgb_array", "human"],
        "is_parallelizable": True, "render_fps": RENDER_FPS}

    def __init__(self, scenario: str | Path | Scenario | None = None,
                 render_mode: str | None = None, view_host: str = "127.0.0.1",
                 view_port: int = 0, **options: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected one of "
                             f"{self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.core = FormationCore(scenario_of(scenario), 1, config_of(options))
        self.possible_agents = list(self.core.agents)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.observation_spaces = dict.fromkeys(self.possible_agents,
                                                self.core.observation_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, self.core.action_space)
        self.state_space = self.core.state_space
        self.max_cycles = self.core.max_cycles
        self._seed: int | None = None
        self._view_host, self._view_port = view_host, int(view_port)
        self._viewer: Any = None  # the human view, from the first render

    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None,
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is not None:
            self._seed = int(seed)
        elif self._seed is None:
            self._seed = self.core.scenario.seed
        else:  # the next seed, drawn from the last one
            self._seed = int(np.random.default_rng(self._seed).integers(2**31))
        obs = self.core.reset([self._seed])[0]
        if self._viewer is not None:
            self._viewer.restart()
        self.agents = list(self.possible_agents)
        infos: dict[str, dict] = {a: {} for a in self.agents}
        return {a: obs[i] for i, a in enumerate(self.agents)}, infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        core = self.core
        a = np.empty((core.N, core._neutral.size))
        a[:] = core._neutral
        for agent, act in actions.items():
            if act is not None:
                a[self._index[agent]] = act
        out = core.step(a[None])
        live = self.agents
        idx = [self._index[g] for g in live]
        obs, trunc = out["obs"][0], bool(out["truncated"])
        rew, term = out["reward"][0].tolist(), out["terminated"][0].tolist()
        parts = {k: out[k][0].tolist() for k in ("formation_error_m", "separation_penalty",
                                                  "effort", "reward_own", "reward_shared",
                                                  "closest_m", "filtered")}
        observations = {g: obs[i] for g, i in zip(live, idx, strict=True)}
        rewards = {g: rew[i] for g, i in zip(live, idx, strict=True)}
        terminations = {g: term[i] for g, i in zip(live, idx, strict=True)}
        truncations = dict.fromkeys(live, trunc)
        infos = {g: {**{k: v[i] for k, v in parts.items()},
                     "terminated_by": core.reasons(0, i)} for g, i in zip(live, idx, strict=True)}
        self.agents = [g for g in live if not (terminations[g] or trunc)]
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return self.core.state()[0]

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self.render_mode == "rgb_array":
            return self.frame()
        self._show()
        return None

    def frame(self) -> np.ndarray:
        """The top view now ``(H, W, 3)`` uint8 (see :mod:`swarm.env.render`)."""
        core = self.core
        slots = core._slots_at(core.drones.step)[:, 0:3]
        leader = core.refs[0].graph.leader if core.refs[0].hold is None else -1
        return top_view(core.x[0], slots, core.alive[0], core._graph_nb, leader,
                        core.lo, core.hi)

    def _show(self) -> None:
        """``"human"``: this decision in the viser view (:mod:`swarm.env.viewer`),
        started at the first render."""
        core = self.core
        if self._viewer is None:
            from swarm.env.viewer import HumanView

            self._viewer = HumanView(core.scenario, self._view_host, self._view_port)
        d, n = core.drones, core.N
        leader = core.refs[0].graph.leader if core.refs[0].hold is None else -1
        self._viewer.show(core.cycles, d.step * d.dt, core.x[0],
                          core._slots_at(d.step)[:, 0:3], d.rotor[:n], core.alive[0], leader)

    @property
    def view_url(self) -> str | None:
        """``"human"``: the view's address once it has started (else None)."""
        return None if self._viewer is None else self._viewer.url

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None


def parallel_env(**options: Any) -> FormationParallelEnv:
    """The parallel form (see the module docstring for the options)."""
    return FormationParallelEnv(**options)


def raw_env(**options: Any) -> Any:
    """The AEC form without the wrappers (still order-enforcing, as
    :func:`parallel_to_aec` makes it)."""
    return parallel_to_aec(parallel_env(**options))


def env(**options: Any) -> Any:
    """The AEC form: out-of-bounds actions clipped, the call order enforced."""
    e = wrappers.ClipOutOfBoundsWrapper(raw_env(**options))
    return wrappers.OrderEnforcingWrapper(e)


def warm() -> None:
    """Load (compiling if need be) what the environment calls: a reset and one step of its
    default scenario (``swarm warmup --parts env``)."""
    e = parallel_env(max_cycles=2)
    e.reset(seed=0)
    e.step({a: e.action_space(a).sample() * 0 for a in e.agents})
    e.close()
