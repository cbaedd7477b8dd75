"""Entry points of the web view: serve a source, replay a run directory, watch a live
bus (``swarm replay``, ``swarm web``, ``swarm launch --web``), and configure a live
source from a scenario.

The parts: :mod:`web.model` (frames, history, events, the source interface),
:mod:`web.replay` (run and compare directories, on ``swarm.analysis.rundir.read_run``),
:mod:`web.live` (a bus), :mod:`web.clock` (replay time), :mod:`web.geometry` (meshes
and layout), :mod:`web.scene` (one swarm's nodes), :mod:`web.camera`, :mod:`web.charts`
and :mod:`web.view` (the viser scene and panel).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import viser

from swarm.analysis import report as swarm_report
from swarm.engine.sim import controller_name
from swarm.scenario import Scenario
from web.cockpit import Cockpit
from web.geometry import drawn_edges
from web.live import LiveSource
from web.model import Source
from web.replay import CompareSource, load_source
from web.scene import ViewConfig
from web.steer_target import SteerTarget
from web.view import SwarmView

__all__ = [
    "SwarmView",
    "ViewConfig",
    "live_main",
    "live_on_bus",
    "live_source",
    "planned_path",
    "replay_main",
    "scenario_settings",
    "serve",
]


def serve(source: Source | CompareSource, host: str = "127.0.0.1", port: int = 0, *,
          config: ViewConfig | None = None, playing: bool = True) -> SwarmView:
    """Start a viser server showing ``source`` and its update loop.

    Args:
        source: what to show (replay, live or compare).
        host: the address to bind (127.0.0.1: this machine only).
        port: the TCP port (0: any free one; see :attr:`SwarmView.port`).
        config: rates, windows and sizes.
        playing: a replay starts playing.

    Returns:
        The running view; call :meth:`SwarmView.close` to stop it.
    """
    server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        return SwarmView(server, source, config, playing=playing).start()
    except BaseException:
        server.stop()
        raise


def _block(view: SwarmView, announce: Callable[[str], None]) -> None:
    announce(f"swarm view: {view.url}  (Ctrl-C to stop)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        view.close()


def replay_main(run_dir: str | Path, host: str = "127.0.0.1", port: int = 8080, *,
                announce: Callable[[str], None] = print) -> None:
    """Serve a run directory (or a compare run directory) until Ctrl-C.

    Args:
        run_dir: written by ``swarm run`` / ``swarm launch`` (or a compare run).
        host: the address to bind.
        port: the TCP port (0: any free one).
        announce: receives the line with the URL.

    Raises:
        web.replay.RunFormatError: the directory does not hold a readable run.
    """
    _block(serve(load_source(run_dir), host, port), announce)


def scenario_settings(scenario: Any, *, kind: str | None = None,
                      coupling: str = "consensus") -> dict[str, Any]:
    """What the live view takes from a ``swarm.scenario.Scenario`` and the launch's
    controller: ``drone_ids``; ``edges`` (the formation graph to draw, each link once:
    for a real ``Scenario`` :func:`swarm.analysis.report.graph_edges`, pinning to the leader
    included; else its ``formation.edges``); ``leader``; ``controller``
    (``swarm.engine.sim.controller_name`` of the kind and coupling, as a run directory's
    manifest names it); ``name``; ``wind_field`` (``swarm.model.wind.WindField`` of the
    scenario's wind and seed, when that module imports) and ``scenario`` itself (a real
    ``Scenario`` only: the formation error needs its offsets, frame and path).

    Args:
        scenario: the run's scenario (None: no settings).
        kind: the inner loops the drones run (``swarm launch --controller``; None: the
            scenario's ``controller.kind``).
        coupling: how the followers get their references (``swarm launch --coupling``).
    """
    if scenario is None:
        return {}
    out: dict[str, Any] = {}
    real = isinstance(scenario, Scenario)
    if real:
        out["scenario"] = scenario
    ids = getattr(scenario, "drone_ids", None)
    if ids is not None:
        out["drone_ids"] = [int(i) for i in ids]
    formation = getattr(scenario, "formation", None)
    pairs = swarm_report.graph_edges(scenario) if real else getattr(formation, "edges", None)
    if pairs:
        out["edges"] = drawn_edges(pairs)
    leader = getattr(formation, "leader", None)
    if leader is not None:
        out["leader"] = int(leader)
    kind = kind or getattr(getattr(scenario, "controller", None), "kind", None)
    if kind:
        out["controller"] = controller_name(str(kind), coupling,
                                            len(getattr(scenario, "drones", ())))
    if getattr(scenario, "name", None):
        out["name"] = str(scenario.name)
    try:
        from swarm.model.wind import WindField

        out["wind_field"] = WindField(scenario.wind, scenario.seed)
    except (ImportError, AttributeError, TypeError, ValueError):
        pass
    return out


def live_source(bus: Any, scenario: Any = None, *, kind: str | None = None,
                coupling: str = "consensus", **overrides: Any) -> LiveSource:
    """A :class:`~web.live.LiveSource` on ``bus``, configured from ``scenario`` (if
    given) and the launch's ``kind`` and ``coupling`` (:func:`scenario_settings`), then
    ``overrides`` (any :class:`~web.live.LiveSource` keyword, or ``drone_ids``)."""
    settings = {**scenario_settings(scenario, kind=kind, coupling=coupling), **overrides}
    name = settings.pop("name", None)
    source = LiveSource(bus, settings.pop("drone_ids", None), **settings)
    if name:
        source.name = name
    source.frame_points = planned_path(scenario)
    return source


def planned_path(scenario: Any, samples: int = 400) -> np.ndarray | None:
    """Where the scenario's drones are meant to fly: each drone's slot on the plan at
    ``samples`` times, ``(samples * N, 3)`` [m] (None without a ``Scenario``).

    A slot is the plan plus the drone's offset *from the leader's*, ``p(t) + o_i - o_L``,
    with the offsets as they stand in the world (:func:`swarm.formation.slots.world_offsets`:
    turned with the path when ``formation.frame = "path"``), as the engine's
    ``References`` and :func:`swarm.analysis.report.formation_errors` place them: the leader flies
    the plan itself. Kept on the live source as ``frame_points``; the camera frames the
    swarm as it is, not this.
    """
    if not isinstance(scenario, Scenario):
        return None
    from swarm.formation.slots import world_offsets
    from swarm.formation.trajectory import evaluate

    t = np.linspace(0.0, scenario.duration_s, samples)
    path = evaluate(scenario.trajectory, t)[:, 0:3]
    off = world_offsets(scenario, t)  # (T, N, 3)
    rel = off - off[:, scenario.leader_index][:, None, :]
    return (path[:, None, :] + rel).reshape(-1, 3)


def live_on_bus(host: str = "127.0.0.1", port: int = 0, *, kind: str | None = None,
                coupling: str = "consensus", config: ViewConfig | None = None,
                announce: Callable[[str], None] = print, control_token: str | None = None
                ) -> Callable[[Any, Any, str, Any, bool], SwarmView]:
    """A callback for ``swarm launch --web`` (and ``swarm run --web``): ``callback(bus,
    scenario, run_id, control, monitor)`` starts the live view on the launcher's own bus
    (no second Zenoh session), hearing the states where the launcher hears them (the
    monitor keys if ``monitor``: the same Zenoh subscription, so the view adds no
    traffic), announces its URL and returns the running view; it stops with the process.

    Args:
        host: the address to bind.
        port: the TCP port (0: any free one).
        kind: the launch's inner loops (``--controller``; None: the scenario's).
        coupling: the launch's coupling (``--coupling``), for the controller's name.
        config: the view's rates, windows and sizes (``bench/web.py`` sets ``pose_hz``).
        announce: receives the line with the URL.
        control_token: with a cockpit, the token a browser must give before it acts
            (None: any browser that reaches the view acts).
    """
    views: list[SwarmView] = []
    targets: list[SteerTarget] = []
    cockpits: list[Cockpit] = []

    def on_bus(bus: Any, scenario: Any, run_id: str, control: Any = None,
               monitor: bool = False) -> SwarmView:
        view = serve(live_source(bus, scenario, kind=kind, coupling=coupling, monitor=monitor),
                     host, port, config=config)
        allow = None
        if control is not None:  # a lock-step launch under a gate: run control, actions
            cockpits.append(Cockpit(view.server, control, scenario, token=control_token,
                                    view=view))
            allow = cockpits[-1].allowed
        # The leader's target, to drag: its position goes to the leader as setpoints.
        targets.append(SteerTarget(view.server, bus, run_id, scenario, allow=allow))
        view.frame_hooks.append(targets[-1].follow)
        views.append(view)  # keeps it referenced for the launch's lifetime
        announce(f"live view of run {run_id}: {view.url}")
        return view

    on_bus.views = views  # type: ignore[attr-defined]
    on_bus.targets = targets  # type: ignore[attr-defined]
    on_bus.cockpits = cockpits  # type: ignore[attr-defined]
    return on_bus


def live_main(bus: Any, host: str = "127.0.0.1", port: int = 8080, *,
              scenario: Any = None, drone_ids: Sequence[int] | None = None,
              kind: str | None = None, coupling: str = "consensus",
              announce: Callable[[str], None] = print) -> None:
    """Serve the drones on a bus until Ctrl-C (``swarm web``).

    Args:
        bus: has ``subscribe_states(callback)`` and ``watch_alive(callback)``
            (``swarm.link.transport.ZenohBus`` or ``InProcessHub().bus(run_id)``).
        host: the address to bind.
        port: the TCP port (0: any free one).
        scenario: the run's ``Scenario``, if known: drone ids, formation edges, leader,
            controller kind, the wind field for the arrows, and what the formation error
            needs (without it the charts can show only the tracking error).
        drone_ids: the drones to show (None: the scenario's, else all heard from).
        kind: the launch's inner loops (None: the scenario's).
        coupling: the launch's coupling, for the controller's name.
        announce: receives the line with the URL.
    """
    overrides = {} if drone_ids is None else {"drone_ids": list(drone_ids)}
    view = serve(live_source(bus, scenario, kind=kind, coupling=coupling, **overrides),
                 host, port)
    # The leader's target, to drag (it needs the scenario: where it starts, whom it steers).
    target = None if scenario is None else SteerTarget(view.server, bus, bus.run_id, scenario)
    if target is not None:
        view.frame_hooks.append(target.follow)
    _block(view, announce)
    del target
