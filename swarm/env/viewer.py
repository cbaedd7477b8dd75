"""``render_mode="human"``: the project's viser web view (:mod:`web`) of an environment's
first copy, live, in the browser.

Each decision publishes every drone's state as a :class:`~swarm.link.messages.StateMessage`
on an in-process bus (:mod:`swarm.link.transport.memory`: no socket of its own), which a
:class:`web.live.LiveSource` reads exactly as it reads a launch's Zenoh bus: so the view
charts the formation error as the run directory defines it, with the tracking error as a
second series. A terminated agent's message carries the ``CRASHED`` flag, the current
leader's the ``LEADER`` flag. The reference published (what the tracking error is
measured from) is the drone's slot on the plan: the environment keeps no log of the
reference the cascade flew. A new episode starts the view's history afresh.

The view's server binds ``view_host`` (127.0.0.1: this machine only) on ``view_port``
(0: any free port); its address is printed and kept in :attr:`HumanView.url`. Between
decisions the environment waits for the wall clock to catch up with the simulation, so
that a person watches it in real time (if the policy is slower, it runs as fast as it
can, and the view shows the real-time factor).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from swarm.link.messages import Flags, StateMessage
from swarm.link.transport.memory import InProcessHub
from swarm.scenario import Scenario

RUN_ID = "formation_v0"
_BEHIND_S = 0.25  # further behind the simulation than this: stop trying to catch up [s]


class HumanView:
    """The live view of one copy; :meth:`show` once a decision, :meth:`close` at the end.

    Args:
        scenario: the environment's scenario (drone ids, graph, wind, offsets).
        host, port: where the view's server listens.
        announce: receives the line with the URL.
        clock, sleep: the wall clock [s] and how to wait (for tests).
    """

    def __init__(self, scenario: Scenario, host: str = "127.0.0.1", port: int = 0, *,
                 announce: Callable[[str], None] = print,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        from web.app import live_source, serve  # (the web view is imported only here)

        hub = InProcessHub()
        self._out = hub.bus(RUN_ID)
        self._in = hub.bus(RUN_ID)
        self.ids = scenario.drone_ids
        self.source = live_source(self._in, scenario)
        self.source.name = f"formation_v0: {scenario.name}"
        self.view = serve(self.source, host, port)
        self.url = self.view.url
        self._clock, self._sleep = clock, sleep
        self._wall0: float | None = None  # the wall time at simulation time 0 [s]
        announce(f"formation_v0 view: {self.url}")

    def restart(self) -> None:
        """A new episode: the view forgets the last one."""
        self.source.restart()
        self._wall0 = None

    def show(self, tick: int, t: float, x: np.ndarray, reference: np.ndarray,
             rotor: np.ndarray, alive: np.ndarray, leader: int) -> None:
        """Publish decision ``tick`` at simulation time ``t`` [s]: states ``x (N, 12)``,
        references ``(N, 3)`` [m], rotor speeds ``(N, 4)`` [rad/s], which drones are
        ``alive (N,)`` and the leader's index (-1: none); then wait for real time."""
        for i, drone in enumerate(self.ids):
            flags = (0 if alive[i] else Flags.CRASHED) | (Flags.LEADER if i == leader else 0)
            self._out.publish_state(StateMessage(
                run_id=RUN_ID, drone_id=drone, tick=tick, t=t,
                state=np.nan_to_num(x[i]), disturbance=np.full(4, np.nan),
                reference=reference[i], rotor_speed=rotor[i], flags=int(flags)))
        now = self._clock()
        if self._wall0 is None or now - (self._wall0 + t) > _BEHIND_S:
            self._wall0 = now - t
        ahead = self._wall0 + t - now
        if ahead > 0:
            self._sleep(ahead)

    def close(self) -> None:
        self.view.close()
        self._in.close()
        self._out.close()
