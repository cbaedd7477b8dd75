"""``swarm ...``: the command line. Argument parsing lives here only; each command calls
a typed function."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
import typing
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from swarm.control import kinds
from swarm.formation.consensus import COUPLINGS, Coupling
from swarm.link.agent_flags import add_agent_arguments
from swarm.link.transport import add_endpoint_arguments
from swarm.model.envelope import DivergenceError
from swarm.scenario import FORMATION_LAWS, FormationLaw, Scenario, ScenarioError, load_scenario


def load(path: str, law: str | None = None, coupling: Coupling = "consensus") -> Scenario:
    """The scenario at ``path``, its formation law replaced by ``law`` if given; a
    CliError if ``coupling`` cannot fly it."""
    from swarm.formation.references import DECENTRALISED_NEEDS_A_PLAN

    s = load_scenario(path)
    if coupling == "decentralised" and s.formation.plan == "leader":
        raise CliError(f"{path}: {DECENTRALISED_NEEDS_A_PLAN}")
    try:
        if law is None:
            return s
        # (Formation checks the choice: a ValueError naming them)
        return replace(s, formation=replace(s.formation, law=typing.cast(FormationLaw, law)))
    except ValueError as exc:
        raise CliError(f"--law: {exc}") from None


@dataclass(frozen=True)
class LiveRun:
    """``swarm run --web`` / ``--foxglove``: what watches a live in-process run, where it
    serves, and the cockpit's start."""

    view: bool = True  # the web view with its cockpit
    foxglove: int | None = None  # Foxglove's WebSocket server on this port (0: any)
    host: str = "127.0.0.1"  # where the servers bind
    port: int = 0  # the web view's port (0: any)
    token: str | None = None  # the cockpit asks a browser for it (None: any browser acts)
    speed: float | None = 1.0  # paced speed (None: as fast as it goes)
    paused: bool = False


def run_main(scenario_path: str, controller: str | None, coupling: Coupling, out: str | None,
             plots: bool, law: str | None = None, steer: str | None = None,
             events: str | None = None, live: LiveRun | None = None,
             mcap: str | None = None) -> Path:
    """``swarm run``: the in-process engine; writes and returns the run directory.
    ``steer``: a ``steering.jsonl`` to replay (a launch's, say); ``events``: an
    ``events.jsonl`` whose actions to fly, or a run directory (its session: the actions
    of its ``events.jsonl`` and, unless ``steer`` is given, its ``steering.jsonl``);
    ``live``: fly it live, paced to the clock, in the web view under its cockpit (pause,
    speed, actions, steering) and/or on Foxglove's topics; ``mcap``: export the run
    there when it is written (:func:`swarm.analysis.export.export_mcap`)."""
    from swarm import actions, setpoints
    from swarm.analysis import rundir
    from swarm.analysis.report import run_metrics, write_run
    from swarm.engine import warmup
    from swarm.engine.sim import simulate

    scenario = load(scenario_path, law, coupling)
    if events is not None and Path(events).is_dir():
        session = Path(events)
        if steer is None and (session / "steering.jsonl").exists():
            steer = str(session / "steering.jsonl")
        events = str(session / "events.jsonl")
    try:
        replayed = [] if steer is None else setpoints.read(steer, scenario.steerable_ids)
    except ValueError as exc:
        raise CliError(f"--steer: {exc}") from None
    try:
        taken = [] if events is None else actions.read(events, scenario)
        scenario = actions.amend(scenario, taken)
    except ValueError as exc:
        raise CliError(f"--events: {exc}") from None
    warmup.ensure(["engine"], scenario, coupling, controller)  # (not timed: once per install)
    path = Path(out) if out else rundir.default_run_dir(scenario.name)
    said = [{"t": 0.0, "kind": "start", "detail": "in-process engine"},
            *(actions.as_event(scenario, a, f"replayed from {events}") for a in taken)]
    t0 = time.perf_counter()
    if live is None:
        result = simulate(scenario, kind=controller, coupling=coupling, steering=replayed)
    else:  # (the start and the cockpit's actions go to events.jsonl as they happen)
        said[0]["detail"] += ", live" + (" under the web view's cockpit" if live.view else "")
        result, interrupted = _fly_live(scenario, controller, coupling,
                                        replayed if steer else None, path, said, live)
        said = []
        if interrupted or not live.view:
            live = None  # (Ctrl-C during the run means: all done)
    wall = time.perf_counter() - t0
    result.events = [*said,
                     *result.events,  # (the losses, slot assignments, safety filter spells)
                     {"t": result.scenario.duration_s, "kind": "stop",
                      "detail": f"wall {wall:.3f} s"}]
    pilot = result.steering
    write_run(result, path, plots=plots, wall_s=wall,
              steering=None if pilot is None else pilot.stats.as_dict())
    if pilot is not None:
        setpoints.write(path / "steering.jsonl", pilot.applied)
    if result.crashes:
        raise DivergenceError(f"{result.crash_line()}; its data so far is in {path}")
    m = run_metrics(result)["swarm"]
    flown = result.scenario
    print(f"{flown.name}: {result.controller}, {flown.duration_s:g} s simulated in "
          f"{wall:.3f} s ({flown.duration_s / wall:.0f}x real time)")
    if len(flown.drones) > 1:
        print(f"  RMS formation error {_metres(m['rms_formation_error_m'])}, max "
              f"{_metres(m['max_formation_error_m'])} ({flown.formation.law} law)")
    print(f"  RMS tracking error {_metres(m['rms_tracking_error_m'])}, "
          f"rotor saturation {m['saturation_time_s']:.3f} s")
    print(f"  run directory: {path}")
    if mcap is not None:
        export_main(str(path), mcap or None, False, False)
    if live is not None:
        print(f"the run is over; the view stays up until Ctrl-C (replay it any time: "
              f"swarm replay {path})", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1.0)
    return path


def _fly_live(scenario: Scenario, controller: str | None, coupling: Coupling,
              replayed: list | None, path: Path, said: list[dict], live: LiveRun
              ) -> tuple[Any, bool]:
    """Fly ``scenario`` in this process under the cockpit's gate
    (:class:`swarm.link.gated_run.GatedRun`), watched as ``live`` says, until its end or
    Ctrl-C; its events so far (``said``, then the cockpit's actions) go to
    ``path/events.jsonl`` as they happen. Returns the result and whether Ctrl-C stopped
    it."""
    import threading

    from swarm.analysis.rundir import EventLog
    from swarm.link.cockpit import RunControl
    from swarm.link.gated_run import GatedRun
    from swarm.link.launch import make_run_id
    from swarm.link.transport import InProcessHub

    hub, run_id = InProcessHub(), make_run_id(scenario.name)
    bus = hub.bus(run_id)  # (the view's, the cockpit's and the steering target's)
    flight = GatedRun(scenario, hub, run_id, controller, coupling, replayed)
    log = EventLog(path / "events.jsonl")
    for ev in said:
        log.add(**ev)
    control = RunControl(scenario, bus, run_id, flight.ticks, log, speed=live.speed,
                         paused=live.paused)
    view = stream = None
    if live.view:
        from web.app import live_on_bus

        view = live_on_bus(live.host, live.port, kind=controller, coupling=coupling,
                           control_token=live.token)(bus, scenario, run_id, control, False)
    if live.foxglove is not None:
        stream = _foxglove_stream(bus, scenario, live.foxglove, live.host, None, False)
    stop, done, got, interrupted = threading.Event(), threading.Event(), [], False

    def fly() -> None:
        try:
            got.append(flight.fly(stop))
        finally:
            done.set()

    # (waits on an event, not Thread.join: a join that Ctrl-C interrupted may return
    # early on the next call, with the thread still flying)
    flying = threading.Thread(target=fly, name="flight", daemon=True)
    try:
        control.begin()
        flying.start()
        if live.paused:  # (the gate lets the first exchange fly, then holds)
            while not done.is_set() and flight.tick < 1:
                done.wait(0.05)
            print(f"paused at t = {flight.tick / scenario.comm_hz:.2f} s: Resume in the view "
                  "flies on", flush=True)
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:  # stop where it stands: what was flown is written
        print("interrupted: writing what was flown", flush=True)
        interrupted = True
        stop.set()
        if flying.ident is None:
            flying.start()  # (it returns at once, with nothing flown)
        done.wait()
    finally:
        control.close()
        log.close()
        if stream is not None:
            stream.close()
    del view
    flight.close()
    if not got:
        raise CliError("the flight stopped without a result (see the log above)")
    if flight.drones.step == 0:
        raise CliError("interrupted before the first exchange: nothing was flown")
    return got[0], interrupted


def _foxglove_stream(bus: Any, scenario: Scenario, port: int | None, host: str,
                     mcap: str | None, monitor: bool) -> Any:
    """A :class:`swarm.link.foxglove_stream.FoxgloveStream` on ``bus``, announced."""
    from swarm.analysis.export import ExportError
    from swarm.link.foxglove_stream import FoxgloveStream

    try:
        stream = FoxgloveStream(bus, scenario, port=port, host=host,
                                mcap=Path(mcap) if mcap else None, monitor=monitor)
    except ExportError as exc:
        raise CliError(str(exc)) from None
    if stream.port is not None:
        print(f"foxglove: ws://{host}:{stream.port} (Foxglove or Lichtblick: open a "
              "connection, Foxglove WebSocket)", flush=True)
    if mcap:
        print(f"foxglove: recording to {mcap}", flush=True)
    return stream


def _check_foxglove() -> None:
    """The foxglove extra is there, or a one-line error (before anything flies)."""
    from swarm.analysis.export import ExportError, foxglove_sdk

    try:
        foxglove_sdk("--foxglove and --mcap")
    except ExportError as exc:
        raise CliError(str(exc)) from None


def paper_main(scenario_path: str, as_json: bool) -> dict:
    """``swarm paper``: the paper's Table 2 beside ours, for every disturbance reading."""
    from swarm.analysis import rundir
    from swarm.analysis.paper import reproduce, table

    result = reproduce(load_scenario(scenario_path))
    print(rundir.dumps(result) if as_json else table(result))
    return result


def compare_main(scenario_path: str, out: str | None, plots: bool, as_json: bool,
                 law: str | None = None, controllers: str | None = None) -> dict:
    """``swarm compare``: consensus-LADRC against decentralised PD on the same wind (the
    2 x 2 design), or with ``controllers`` the kinds named there (the paper's Table 5)."""
    from swarm.analysis import rundir
    from swarm.engine import warmup

    scenario = load(scenario_path, law, "decentralised" if controllers is None else "consensus")
    warmup.ensure(["engine"], scenario)
    path = Path(out) if out else rundir.default_run_dir(scenario.name, tag="compare")
    if controllers is not None:
        from swarm.analysis.compare_kinds import compare_kinds
        from swarm.analysis.compare_kinds import table as kinds_table

        names = [k.strip() for k in controllers.split(",") if k.strip()]
        for k in names:
            _check_kind(k, "--controllers")
        report = compare_kinds(scenario, names, path, plots=plots)
        text, crashed = kinds_table(report), [k for k in names if report[k]["crashes"]]
    else:
        from swarm.analysis.compare import CONTROLLERS, compare, table

        report = compare(scenario, path, plots=plots)
        text, crashed = table(report), [n for n in CONTROLLERS if report[n]["crashes"]]
    print(rundir.dumps(report) if as_json else text)
    if crashed:
        c = report[crashed[0]]["crashes"][0]
        raise DivergenceError(f"{scenario.name}: {', '.join(crashed)}: drone {c['drone_id']} "
                              f"left the flight envelope at t = {c['t']:.3f} s "
                              f"({c['reason']}); the runs so far are in {path}")
    if not as_json:
        print(f"\nrun directory: {path}")
    return report


def _check_kind(kind: str, flag: str) -> None:
    """A CliError naming ``flag`` unless ``kind`` is a controller kind."""
    try:
        kinds.code(kind)
    except ValueError as exc:
        raise CliError(f"{flag}: {exc}") from None


def _load_controller_modules(modules: list[str]) -> None:
    """Import the modules that register controllers (``--controller-module``)."""
    try:
        kinds.load_modules(modules)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _stop_on_signals() -> None:
    """SIGINT and SIGTERM stop a launch as Ctrl-C does (every drone stopped, what was
    flown written): ``kill PID`` too, and Ctrl-C of a launch a shell started in the
    background (``swarm launch ... &``), which inherits SIGINT ignored and so would
    never raise KeyboardInterrupt."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.default_int_handler)


def launch_main(args: argparse.Namespace) -> Path:
    """``swarm launch``: one process per drone over Zenoh; writes the run directory."""
    from swarm.link.launch import LaunchError, LaunchOptions, launch
    from swarm.link.transport import endpoints_from_args
    from swarm.ranges import parse_ids

    try:  # ('--local ,': none here, every drone joins from elsewhere)
        local = (None if args.local is None else () if not args.local.strip(" ,")
                 else parse_ids(args.local))
    except ValueError as exc:
        raise CliError(f"--local: {exc}") from None
    token = _web_token(args)
    watchers: list[Any] = []  # each called with the launcher's bus (see LaunchOptions.on_bus)
    if args.web:
        from web.app import live_on_bus

        watchers.append(live_on_bus(args.host, args.port, kind=args.controller,
                                    coupling=args.coupling, control_token=token))
    streams: list[Any] = []
    if args.foxglove is not None or args.mcap:
        _check_foxglove()

        def stream(bus: Any, scenario: Scenario, run_id: str, control: Any,
                   monitor: bool) -> None:
            streams.append(_foxglove_stream(bus, scenario, args.foxglove, args.host,
                                            args.mcap, monitor))
        watchers.append(stream)

    def on_bus(*seen: Any) -> None:
        for watch in watchers:
            watch(*seen)
    # Watching a lock-step run that ends in seconds helps nobody: --web and --foxglove
    # pace to real time, or, --web --lockstep, the cockpit paces the gate (at --speed).
    watched = args.web or args.foxglove is not None
    if args.lockstep and not watched:
        raise CliError("--lockstep: only with --web or --foxglove (a launch is lock-step "
                       "unless --realtime)")
    realtime = args.realtime or (watched and not args.lockstep)
    try:
        endpoints = endpoints_from_args(args)
    except ValueError as exc:  # (--tls with a tcp/ endpoint, --tls and --auth)
        raise CliError(str(exc)) from None
    cockpit = args.web  # (lock-step or real time: the gate holds the drones either way)
    speed = _speed(args.speed)
    if realtime and (speed is None or speed > 1.0):
        raise CliError(f"--speed: {args.speed}: a real-time run goes no faster than 1x "
                       "(add --lockstep)")
    opts = LaunchOptions(scenario=Path(args.scenario), out=Path(args.out) if args.out else None,
                         realtime=realtime, endpoints=endpoints,
                         coupling=args.coupling, kind=args.controller, local_ids=local,
                         fetch_timeout_s=args.fetch_timeout,
                         stall_timeout_s=args.stall_timeout, plots=not args.no_plots,
                         topology=args.topology, on_bus=on_bus if watchers else None,
                         controller_modules=tuple(args.controller_module),
                         steer=Path(args.steer) if args.steer else None,
                         events=Path(args.events) if args.events else None,
                         cockpit=cockpit, speed=speed, paused=args.paused,
                         processes=args.processes)
    _stop_on_signals()
    try:
        path = launch(opts)
    except LaunchError as exc:
        raise CliError(str(exc)) from None
    finally:
        for s in streams:  # (the recording is whole, the Foxglove server stops)
            s.close()
    status = _print_launch_summary(path)
    if args.web and status != "interrupted":  # Ctrl-C during the run means: all done
        print("the run is over; the view stays up until Ctrl-C "
              f"(replay it any time: swarm replay {path})", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1.0)
    return path


def _speed(text: str) -> float | None:
    """``--speed``: one of the cockpit's speeds, or "max" (None)."""
    from swarm.link.cockpit import SPEEDS, check_speed

    if text.strip().lower() == "max":
        return None
    try:
        x = float(text)
        check_speed(x)
    except ValueError:
        raise CliError(f"--speed: expected one of {', '.join(f'{v:g}' for v in SPEEDS)} or "
                       f"'max', got {text!r}") from None
    return x


def _metres(v: float | None) -> str:
    """A metric in metres, or why there is none (no sample in the metrics' window)."""
    return "n/a (no sample after the take-off window)" if v is None else f"{v:.4f} m"


def _print_launch_summary(path: Path) -> str:
    from swarm.analysis.rundir import read_run

    run = read_run(path)
    m, man = run.metrics["swarm"], run.manifest
    shards = man.get("shards")  # (the local processes of a launch in shards)
    where = (f"{len(man['drone_ids'])} drones in {len(shards)} local processes" if shards
             else f"{len(man['drone_ids'])} processes")
    print(f"{man['scenario']}: {man['controller']} over {where} "
          f"({'real-time' if man.get('realtime') else 'lock-step'}), {man['status']}, "
          f"wall {man['wall_s']:.2f} s" + (f" (drones started in {man['startup_s']:.1f} s)"
                                           if man.get("startup_s") is not None else ""))
    print(f"  RMS formation error {_metres(m['rms_formation_error_m'])}, max "
          f"{_metres(m['max_formation_error_m'])}; RMS tracking "
          f"{_metres(m['rms_tracking_error_m'])}")
    for f in man.get("faults", []):
        t = "?" if f["t"] is None else f"{f['t']:.2f}"
        seen = ("" if f["detected_in_s"] is None
                else f", seen in {f['detected_in_s'] * 1e3:.0f} ms")
        role = "the leader " if f["was_leader"] else ""
        took = (f"; drone {f['taken_over_by']} took over" if f["taken_over_by"] is not None
                else "; the formation holds" if f["was_leader"] else "")
        print(f"  lost: {role}drone {f['drone_id']} at t = {t} s ({f['why']}{seen}){took}")
    for ev in run.events:
        if ev["kind"] in ("stall", "interrupted", "killed"):
            print(f"  event: {ev['kind']} drone {ev.get('drone_id')} at t={ev.get('t')}: "
                  f"{ev.get('detail')}")
    refused = man.get("refused_states") or {}
    if refused.get("conflicting") or refused.get("too_far_ahead"):
        who = ", ".join(f"drone {i}: {v['conflicting']} + {v['too_far_ahead']}"
                        for i, v in refused.get("by_drone", {}).items())
        print(f"  refused states: {refused['conflicting']} conflicting (a sender's tick said "
              f"twice, differently), {refused['too_far_ahead']} too far ahead of the "
              f"barrier ({who}); no honest drone sends these: a rogue publisher? "
              "(the bus has no access control)")
    if man.get("faults"):
        print(f"  survivors: RMS formation error {_metres(m['rms_formation_error_m'])}, max "
              f"{_metres(m['max_formation_error_m'])} (against the current leader)")
    print(f"  run directory: {path}")
    return man["status"]


def agent_main(args: argparse.Namespace) -> int:
    """``swarm agent``: one drone process (what ``swarm launch`` starts per drone)."""
    from agents.drone import main as drone_main
    from agents.drone import options_from_args

    try:
        opts = options_from_args(args)
    except ValueError as exc:  # a bad --run-id
        raise CliError(str(exc)) from None
    return drone_main(opts)


def certs_main(folder: str, drones: str | None, days: int = 365, passwords: bool = False,
               force: bool = False, shards: Sequence[str] = ()) -> list[Path]:
    """``swarm certs``: the CA, the launcher's and each drone's and shard's certificate
    and key (and with ``passwords`` a ``--auth`` file) in ``folder``, adding to a CA that
    is there; returns the files written."""
    from swarm.link.certs import CertError, write_certs
    from swarm.ranges import format_ids, parse_ids

    try:
        ids = parse_ids(drones) if drones is not None else ()
    except ValueError as exc:
        raise CliError(f"--drones: {exc}") from None
    try:
        groups = [parse_ids(g) for g in shards]
    except ValueError as exc:
        raise CliError(f"--shards: {exc}") from None
    if not ids and not groups:
        raise CliError("swarm certs: --drones IDS, --shards IDS [IDS ...] or both")
    if days <= 0:
        raise CliError(f"--days: must be > 0, got {days}")
    try:
        import cryptography  # noqa: F401  (the secure extra)
    except ImportError:
        raise CliError("swarm certs needs the cryptography package: "
                       "pip install 'ladrc-swarm[secure]'") from None
    try:
        written = write_certs(folder, ids, groups, days=days, force=force,
                              passwords=passwords)
    except CertError as exc:
        raise CliError(str(exc)) from None
    whom = ", ".join([*([f"drones {format_ids(ids)}"] if ids else []),
                      *(f"shard {format_ids(g)}" for g in groups)])
    certs = sum(p.suffix == ".pem" and p.stem != "ca" for p in written)
    made = (f"a new CA and {certs} certificates (the launcher, {whom})"
            if Path(folder) / "ca.pem" in written else
            f"{certs} certificates added, signed by the CA there ({whom}; those there kept)")
    print(f"{folder}: {made}; private keys at mode 0600 (a drone's or a shard's machine "
          "needs ca.pem, every .pem and only its own .key)")
    return written


def margins_main(scenario_path: str, motor_tau_s: float | None, as_json: bool,
                 delay_ms: float | None = None, motor_tau_ms: float = 20.0,
                 out: str | None = None, plots: bool = True) -> dict:
    """``swarm margins``: gain, phase and disk margins and the sensitivity peaks of every
    inner loop at hover, continuous and at the sample rate
    (:mod:`swarm.analysis.margins.inner`), then the paper's roll block
    (:func:`swarm.analysis.margins.roll.roll_margins`, in ``paper_roll``).
    ``motor_tau_s`` (``--motor-tau S``, the older flag) overrides ``motor_tau_ms``."""
    from swarm.analysis import rundir
    from swarm.analysis.margins.inner import inner_loops, inner_margins, inner_table
    from swarm.analysis.margins.roll import roll_margins, table

    s = load_scenario(scenario_path)
    tau = motor_tau_ms * 1e-3 if motor_tau_s is None else motor_tau_s
    delay = None if delay_ms is None else delay_ms * 1e-3
    if tau <= 0:
        raise CliError(f"--motor-tau-ms: must be > 0, got {tau * 1e3:g}")
    if delay is not None and delay < 0:
        raise CliError(f"--delay-ms: must be >= 0, got {delay_ms:g}")
    res = inner_margins(s.controller, s.vehicle, s.dt_s, delay, tau)
    res["scenario"] = s.name
    # (the roll block, as the README has it: one sample of delay, this motor lag)
    res["paper_roll"] = roll_margins(s.vehicle, s.controller.ladrc.phi, s.controller.pd.kp,
                                     s.controller.pd.kd, s.dt_s, tau)
    path = None
    if plots:
        from swarm.analysis.margins.plots import write_plots

        path = Path(out) if out else rundir.default_run_dir("margins")
        write_plots(inner_loops(s.controller, s.vehicle, s.dt_s, res["delay_s"], tau), path)
        res["run_dir"] = str(path)
        (path / "margins.json").write_text(rundir.dumps(res))
    # Strict JSON: an infinite margin (no crossover) and a figure that has none are null.
    if as_json:
        print(rundir.dumps(res))
    else:
        print(f"{inner_table(res)}\n\nThe paper's roll-loop claims\n{table(res['paper_roll'])}")
        if path is not None:
            print(f"\nrun directory: {path}")
    return res


class CliError(Exception):
    """A user error the command reports in one line (exit code 2)."""


def tune_main(scenario_path: str, channel: str, wo: str, wc: str, trials: int, seed: int,
              workers: int | None, executor: str, scheduler: str | None, out: str | None,
              as_json: bool, robustness: bool, duration_s: float, batch: int,
              pm_min_deg: float) -> dict:
    """``swarm tune``: Monte Carlo over one channel's ``omega_o x omega_c`` grid; writes
    heat maps, ``tune.json`` and the trial into a run directory, prints the table."""
    from typing import cast

    from swarm.analysis import rundir
    from swarm.analysis.tune import ExecutorError, default_workers, parse_grid, trial_scenario, tune
    from swarm.analysis.tune.executors import Executor
    from swarm.analysis.tune.report import table, write
    from swarm.analysis.tune.trials import Channel

    try:
        grid_o, grid_c = parse_grid(wo, "--wo"), parse_grid(wc, "--wc")
    except ValueError as exc:
        raise CliError(str(exc)) from None
    s = load_scenario(scenario_path)
    n = default_workers() if workers is None else workers
    try:
        res = tune(s, cast("Channel", channel), grid_o, grid_c, trials=trials, seed=seed,
                   workers=n, executor=cast("Executor", executor), scheduler=scheduler,
                   duration_s=duration_s, batch=batch, robustness=robustness,
                   pm_min_deg=pm_min_deg)
    except (ExecutorError, ValueError) as exc:
        raise CliError(str(exc)) from None
    path = Path(out) if out else rundir.default_run_dir(s.name, tag=f"tune-{channel}")
    write(res, trial_scenario(s, cast("Channel", channel), duration_s), path)
    print(rundir.dumps(res) if as_json else table(res))
    if not as_json:
        print(f"\nrun directory: {path}")
    return res


def check_main(scenario_path: str, as_json: bool) -> Scenario:
    """``swarm check``: validate without flying; print the scenario with every default
    explicit (what a run would keep), then ``SCENARIO: ok (N drones, D s, ...)``."""
    import dataclasses

    from swarm.analysis import rundir
    from swarm.scenario import scenario_to_toml, summary

    s = load_scenario(scenario_path)  # a bad file raises ScenarioError: exit 2
    if as_json:
        print(rundir.dumps({"scenario": scenario_path, "ok": True, "summary": summary(s),
                            "config": dataclasses.asdict(s)}))
    else:
        print(scenario_to_toml(s))
        print(f"{scenario_path}: ok ({summary(s)})")
    return s


def steer_main(args: argparse.Namespace) -> int:
    """``swarm steer``: the keyboard in a terminal steers a launch's drone."""
    from swarm.link.steer import terminal
    from swarm.link.transport import endpoints_from_args

    if not args.step > 0:
        raise CliError(f"--step: must be > 0, got {args.step:g}")
    try:
        sent = terminal(args.run_id, args.drone, endpoints=endpoints_from_args(args),
                        step=args.step, timeout_s=args.wait)
    except (LookupError, ValueError) as exc:  # (no such run here; a malformed run id)
        raise CliError(str(exc)) from None
    print(f"{args.run_id}: {sent} setpoints sent")
    return sent


def scenarios_main() -> dict[str, str]:
    """``swarm scenarios``: the shipped scenarios, one line each (what any command that
    takes a scenario also takes by name)."""
    from swarm.scenario import shipped_folder, shipped_scenarios, summary

    lines = {}
    for name, path in shipped_scenarios().items():
        s = load_scenario(path)
        n = len(s.drones)
        lines[name] = (f"{n} drone{'s' if n != 1 else ''}, {s.duration_s:g} s: "
                       f"{s.description or summary(s)}")
    width = max(map(len, lines), default=0)
    for name, line in lines.items():
        print(f"{name:<{width}}  {line}")
    print(f"({len(lines)} in {shipped_folder()})")
    return lines


def warmup_main(scenario_path: str, parts: str) -> float:
    """``swarm warmup``: compile (or load) the kernels of ``parts`` for a scenario now."""
    from swarm.engine import warmup
    from swarm.env import formation_v0

    names = [p.strip() for p in parts.split(",") if p.strip()]
    s = load_scenario(scenario_path)
    known = {**warmup.steps(s), "env": warmup.Step("the PettingZoo environment",
                                                   formation_v0.warm)}
    bad = [p for p in names if p not in known]
    if bad or not names:
        raise CliError(f"--parts: expected some of {','.join(known)}, got {parts!r}")
    took = warmup.compile_once({p: step for p, step in known.items() if p in names})
    print(f"{', '.join(names)}: ready in {took:.1f} s (cache {warmup.cache_folder()})")
    return took


def gather_main(run_dir: str, folders: list[str], plots: bool) -> list[int]:
    """``swarm gather``: merge drones' logs copied from other machines into a run."""
    from swarm.link.launch import gather

    try:
        merged = gather(Path(run_dir), [Path(f) for f in folders], plots=plots)
    except (OSError, ValueError) as exc:
        raise CliError(str(exc)) from None
    print(f"{run_dir}: merged drones {merged}")
    _print_launch_summary(Path(run_dir))
    return merged


def replay_main(run_dir: str, host: str, port: int) -> None:
    """``swarm replay``: the web view of a run directory (or a compare directory)."""
    from web.app import replay_main as serve_replay
    from web.sources import RunFormatError

    try:
        serve_replay(run_dir, host, port)
    except RunFormatError as exc:
        raise CliError(f"{exc} (not a run directory of swarm run, launch or compare)") from None


def render_main(run_dir: str, out: str, fps: float, speed: float, size: str) -> dict:
    """``swarm render``: a run or a compare directory as an MP4 or a GIF."""
    from web.render import RenderError, render
    from web.sources import RunFormatError

    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise CliError(f"--size: expected WIDTHxHEIGHT, got {size!r}") from None
    t0 = time.perf_counter()
    try:
        info = render(run_dir, out, fps=fps, speed=speed, size=(w, h))
    except RenderError as exc:
        raise CliError(str(exc)) from None
    except (RunFormatError, FileNotFoundError) as exc:
        raise CliError(f"{exc} (not a run directory of swarm run, launch or compare)") from None
    print(f"{info['out']}: {info['frames']} frames, {w}x{h}, {fps:g} fps "
          f"({info['duration_s']:.1f} s simulated at {speed:g}x), rendered in "
          f"{time.perf_counter() - t0:.1f} s")
    return info


def export_main(run_dir: str, mcap: str | None, ros2: bool, as_json: bool) -> dict:
    """``swarm export``: a run, a launch or a compare directory as MCAP."""
    from swarm.analysis import rundir
    from swarm.analysis.export import ExportError, export_mcap

    try:
        info = export_mcap(run_dir, mcap, ros2=ros2)
    except (ExportError, FileNotFoundError) as exc:
        raise CliError(str(exc)) from None
    if as_json:
        print(rundir.dumps(info))
    else:
        print(f"{info['out']}: {info['messages']} messages on {len(info['topics'])} topics "
              f"({'ROS 2, CDR' if ros2 else 'Foxglove schemas and JSON'}), written in "
              f"{info['seconds']:.1f} s; log time = epoch {info['epoch_ns']} ns + simulated "
              "time")
    return info


def web_main(args: argparse.Namespace) -> None:
    """``swarm web``: the live view of a launch, here or elsewhere."""
    from swarm.link.transport import ZenohBus, endpoints_from_args
    from web.app import live_main

    scenario = load_scenario(args.scenario) if args.scenario else None
    try:
        bus = ZenohBus(args.run_id, endpoints_from_args(args))
    except (ValueError, ConnectionError) as exc:  # (--tls with a tcp/ endpoint, no such
        raise CliError(str(exc)) from None  # certificate, a malformed run id, no router)
    with bus:
        live_main(bus, args.host, args.port, scenario=scenario, kind=args.controller,
                  coupling=args.coupling)


def _web_flags(p: argparse.ArgumentParser) -> None:
    """The cockpit's flags, for ``swarm run --web`` and ``swarm launch --web``."""
    p.add_argument("--web-control", choices=("open", "token"), default="open",
                   help="with --web: 'token' prints a token that a browser must "
                        "give before it acts (others watch); default: any browser that "
                        "reaches the view acts")
    p.add_argument("--paused", action="store_true",
                   help="with --web: start paused at the first tick (Resume flies it)")
    p.add_argument("--speed", default="1", metavar="X",
                   help="with --web: the start speed, 0.25 to 8 times real time, or 'max' "
                        "(as fast as it goes; for a launch lock-step only, as is above "
                        "1x); default 1")
    p.add_argument("--host", default="127.0.0.1", help="web view host (with --web)")
    p.add_argument("--port", type=int, default=0, help="web view port, 0 = free (with --web)")


def _foxglove_flags(p: argparse.ArgumentParser, mcap_help: str) -> None:
    p.add_argument("--foxglove", nargs="?", type=int, const=8765, default=None,
                   metavar="PORT",
                   help="stream it live on Foxglove's WebSocket protocol (default port 8765, "
                        "0: any free one; bound to --host), paced to the clock")
    p.add_argument("--mcap", default=None, metavar="FILE", help=mcap_help)


def _web_token(args: argparse.Namespace) -> str | None:
    """``--web-control token``: a new token, printed (None: open control)."""
    if args.web_control == "token" and not args.web:
        raise CliError("--web-control token: the token guards the web view's cockpit "
                       "(add --web)")
    if args.paused and not args.web:
        raise CliError("--paused: only the web view's cockpit can resume it (add --web)")
    if args.web_control != "token":
        return None
    import secrets

    token = secrets.token_urlsafe(12)
    print(f"control token (the cockpit asks for it): {token}", flush=True)
    return token


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a scenario in-process and write a run directory")
    r.add_argument("scenario")
    r.add_argument("--controller", default=None,
                   help=f"controller kind: {', '.join(kinds.BUILTIN)} or a registered one "
                        "(default: the scenario's)")
    _module_flag(r)
    r.add_argument("--coupling", choices=COUPLINGS,
                   default="consensus", help="how followers get their references")
    r.add_argument("--out", default=None, help="run directory (default runs/<time>-<name>)")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.add_argument("--law", choices=FORMATION_LAWS, default=None,
                   help="consensus law (default: the scenario's formation.law)")
    r.add_argument("--steer", default=None, metavar="FILE",
                   help="replay these setpoints at their ticks (a run's steering.jsonl)")
    r.add_argument("--events", default=None, metavar="FILE|RUN_DIR",
                   help="fly the actions of this events.jsonl at their ticks (losses, gusts, "
                        "shapes), or replay a run's session (its actions and setpoints)")
    r.add_argument("--web", action="store_true",
                   help="fly it live in the web view (viser) with its cockpit (pause, step, "
                        "speed, steering, lose a drone, gusts, shapes), paced to the clock")
    _web_flags(r)
    _foxglove_flags(r, "export the run there once written (the foxglove extra)")

    pp = sub.add_parser("paper", help="reproduce the paper's Table 2 beside its values")
    pp.add_argument("scenario", nargs="?", default="paper_step")
    pp.add_argument("--json", action="store_true", help="print one JSON object")
    c = sub.add_parser("compare", help="consensus-LADRC vs decentralised PD, same wind")
    c.add_argument("scenario")
    c.add_argument("--out", default=None, help="run directory (default runs/<time>-<name>-compare)")
    c.add_argument("--no-plots", action="store_true")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.add_argument("--law", choices=FORMATION_LAWS, default=None,
                   help="consensus law (default: the scenario's formation.law)")
    c.add_argument("--controllers", default=None, metavar="K1,K2,...",
                   help="compare these controller kinds instead (the paper's Table 5), "
                        "e.g. ladrc,pd,smc,backstepping,mpc")
    _module_flag(c)
    mg = sub.add_parser("margins", help="inner-loop margins and sensitivity peaks at hover")
    mg.add_argument("scenario", nargs="?", default="paper_step")
    mg.add_argument("--delay-ms", type=float, default=None, metavar="MS",
                    help="input delay of the delay cases [ms] (default: one sample)")
    mg.add_argument("--motor-tau-ms", type=float, default=20.0, metavar="MS",
                    help="first-order motor lag of the last case [ms] (default 20)")
    mg.add_argument("--motor-tau", type=float, default=None, metavar="S",
                    help="the same in seconds (the older flag; overrides --motor-tau-ms)")
    mg.add_argument("--out", default=None, help="run directory (default runs/<time>-margins)")
    mg.add_argument("--no-plots", action="store_true", help="no plots and no run directory")
    mg.add_argument("--json", action="store_true")

    la = sub.add_parser("launch", help="one OS process per drone over Zenoh (loopback)")
    la.add_argument("scenario")
    la.add_argument("--realtime", action="store_true",
                    help="pace to the wall clock (default: lock-step, exact)")
    la.add_argument("--web", action="store_true",
                    help="serve the live view (viser) with its cockpit (pause, step, speed, "
                         "lose a drone, gusts, shapes); paces to real time unless --lockstep")
    la.add_argument("--lockstep", action="store_true",
                    help="with --web or --foxglove: run lock-step (exact, and with --web any "
                         "speed) instead of real time")
    _web_flags(la)
    _foxglove_flags(la, "record the states there while it flies (the foxglove extra)")
    la.add_argument("--out", default=None, help="run directory (default runs/<time>-<name>)")
    la.add_argument("--controller", default=None,
                    help="controller kind (default: the scenario's)")
    _module_flag(la)
    la.add_argument("--coupling", choices=COUPLINGS, default="consensus")
    la.add_argument("--local", default=None, metavar="IDS",
                    help="the drones to start here, e.g. 0,1 or 0-5 (others join with "
                         "'swarm agent' from elsewhere)")
    la.add_argument("--processes", type=int, default=None, metavar="P",
                    help="fly the local drones in P processes, shards of consecutive ids "
                         "(default: a process each); remote shards join with "
                         "'swarm agent --ids'")
    la.add_argument("--topology", choices=("auto", "mesh", "star"), default="auto",
                    help="lock-step exchange: peers straight to their neighbours, or a star "
                         "through the launcher (auto: star above 3 neighbours a drone on "
                         "average)")
    la.add_argument("--fetch-timeout", type=float, default=20.0, metavar="S",
                    help="with --local: wait up to S seconds for each remote drone's logs")
    la.add_argument("--stall-timeout", type=float, default=5.0, metavar="S",
                    help="end the run if a drone makes no progress for S seconds")
    la.add_argument("--no-plots", action="store_true")
    la.add_argument("--steer", default=None, metavar="FILE",
                    help="the steered drones replay these setpoints at their ticks (a run's "
                         "steering.jsonl); live setpoints are taken too")
    la.add_argument("--events", default=None, metavar="FILE",
                    help="the drones fly the actions of this events.jsonl at their ticks "
                         "(a cockpit session's losses, gusts and shapes)")
    add_endpoint_arguments(la)

    ga = sub.add_parser("gather", help="merge logs copied from drones that flew elsewhere")
    ga.add_argument("run_dir", help="the launch's run directory")
    ga.add_argument("folders", nargs="+",
                    help="each a remote drone's --out folder (or its drones/<id>/)")
    ga.add_argument("--no-plots", action="store_true")

    rp = sub.add_parser("replay", help="web view of a run directory (play, pause, seek)")
    rp.add_argument("run_dir")
    rp.add_argument("--host", default="127.0.0.1", help="bind address (default: this machine)")
    rp.add_argument("--port", type=int, default=8080, help="TCP port, 0 = any free one")

    rn = sub.add_parser("render", help="a run or compare directory as a video (MP4 or GIF)")
    rn.add_argument("run_dir")
    rn.add_argument("--out", required=True, metavar="FILE", help="FILE.mp4 or FILE.gif")
    rn.add_argument("--fps", type=float, default=20.0, help="frames a second (default 20)")
    rn.add_argument("--speed", type=float, default=1.0,
                    help="simulated seconds a second of video (default 1)")
    rn.add_argument("--size", default="960x540", metavar="WxH", help="pixels, even")

    ex = sub.add_parser("export", help="a run or compare directory as an MCAP recording "
                                       "(Foxglove, Lichtblick, PlotJuggler, ros2 bag)")
    ex.add_argument("run_dir")
    ex.add_argument("--mcap", nargs="?", const="", default="", metavar="FILE",
                    help="write MCAP here (default RUN_DIR/run.mcap, or run-ros2.mcap)")
    ex.add_argument("--ros2", action="store_true",
                    help="ROS 2 messages (PoseStamped, Odometry, TFMessage; CDR), for ros2 "
                         "bag play")
    ex.add_argument("--json", action="store_true", help="print one JSON object")

    wb = sub.add_parser("web", help="live web view of a running launch")
    wb.add_argument("--run-id", required=True, help="the launch's run id (it prints it)")
    wb.add_argument("--scenario", default=None,
                    help="the launch's scenario (formation edges, wind arrows)")
    wb.add_argument("--host", default="127.0.0.1", help="bind address (default: this machine)")
    wb.add_argument("--port", type=int, default=8080, help="TCP port, 0 = any free one")
    wb.add_argument("--controller", default=None,
                    help="the launch's --controller, to name it (default: the scenario's)")
    wb.add_argument("--coupling", choices=COUPLINGS, default="consensus",
                    help="the launch's --coupling, to name it")
    add_endpoint_arguments(wb)

    ck = sub.add_parser("check", help="validate a scenario without flying it; print it in full")
    ck.add_argument("scenario")
    ck.add_argument("--json", action="store_true", help="print one JSON object")
    _module_flag(ck)

    tu = sub.add_parser("tune", help="Monte Carlo tuning of one LADRC channel's "
                        "omega_o / omega_c (the paper's Table 4)")
    tu.add_argument("scenario")
    tu.add_argument("--channel", choices=("roll", "pitch", "yaw", "z"), default="roll")
    tu.add_argument("--wo", default="60:120:13", metavar="LO:HI:N",
                    help="observer bandwidths [rad/s] (default 60:120:13)")
    tu.add_argument("--wc", default="15:45:13", metavar="LO:HI:N",
                    help="controller bandwidths [rad/s] (default 15:45:13)")
    tu.add_argument("--trials", type=int, default=16, help="random trials a grid point")
    tu.add_argument("--seed", type=int, default=0, help="seeds the draws (all points share them)")
    tu.add_argument("--workers", type=int, default=None,
                    help="local worker processes (default: every core)")
    tu.add_argument("--executor", choices=("local", "dask"), default="local")
    tu.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="with --executor dask: the cluster's scheduler, e.g. tcp://host:8786")
    tu.add_argument("--out", default=None,
                    help="run directory (default runs/<time>-<name>-tune-<channel>)")
    tu.add_argument("--json", action="store_true", help="print tune.json's object")
    tu.add_argument("--robustness", action="store_true",
                    help="worst and 95th-percentile settling time and margin of the best gains")
    tu.add_argument("--duration", type=float, default=5.0, metavar="S",
                    help="simulated time a trial [s]")
    tu.add_argument("--batch", type=int, default=250, help="trials a batch (one worker's job)")
    tu.add_argument("--pm-min", type=float, default=30.0, metavar="DEG",
                    help="eligible points have at least this nominal phase margin [deg]")

    sub.add_parser("scenarios", help="list the shipped scenarios (each takes its name)")
    wu = sub.add_parser("warmup", help="compile the kernels now (once per install; "
                        "launch and run do it when needed)")
    wu.add_argument("scenario", nargs="?", default="triangle_wind")
    wu.add_argument("--parts", default="drone,engine,env", metavar="P1,P2",
                    help="what to compile: drone (a drone process), engine (swarm run), "
                         "env (formation_v0); default all")

    st_ = sub.add_parser("steer", help="steer a running launch's leader from the keyboard")
    st_.add_argument("run_id", help="the launch's run id (it prints it)")
    st_.add_argument("--drone", type=int, default=None,
                     help="the drone to steer (default: the one whose states say it leads)")
    st_.add_argument("--step", type=float, default=0.5, metavar="MPS",
                     help="velocity change per key press [m/s] (default 0.5)")
    st_.add_argument("--wait", type=float, default=10.0, metavar="S",
                     help="how long to look for the run's drones [s] (default 10)")
    add_endpoint_arguments(st_)

    ag = sub.add_parser("agent", help="run one drone, or a shard of several (--ids), against "
                        "a launch (here or elsewhere)")
    add_agent_arguments(ag)

    ce = sub.add_parser("certs", help="a CA and a certificate per drone and the launcher, "
                        "for --tls DIR (the secure extra)")
    ce.add_argument("dir", help="the folder to write (ca.pem, launcher.pem, drone-<id>.pem, "
                                "each with its .key)")
    ce.add_argument("--drones", default=None, metavar="IDS",
                    help="a certificate for each of these drones, e.g. 0-11 or 0,2,5-7")
    ce.add_argument("--shards", nargs="+", default=[], metavar="IDS",
                    help="a certificate for each shard, a process of these drones: "
                         "--shards 0-5 6-11 (as swarm launch --processes 2 splits 0-11)")
    ce.add_argument("--days", type=int, default=365, help="validity [days] (default 365)")
    ce.add_argument("--passwords", action="store_true",
                    help="also DIR/passwords.txt, a name:password line each, for --auth")
    ce.add_argument("--force", action="store_true",
                    help="a new CA and every certificate anew (the default adds to a CA "
                         "that is there, and keeps its certificates)")
    return p


def _module_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller-module", action="append", default=[], metavar="FILE",
                        help="a .py file (or module name) that registers controller kinds "
                             "(swarm.control.kinds.register); repeatable")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _load_controller_modules(getattr(args, "controller_module", []))
        if getattr(args, "controller", None) is not None and args.command != "web":
            _check_kind(args.controller, "--controller")
        if args.command == "run":
            token = _web_token(args)
            if args.foxglove is not None or args.mcap:
                _check_foxglove()
            live = (LiveRun(args.web, args.foxglove, args.host, args.port, token,
                            _speed(args.speed), args.paused)
                    if args.web or args.foxglove is not None else None)
            run_main(args.scenario, args.controller, args.coupling, args.out,
                     not args.no_plots, args.law, args.steer, args.events, live, args.mcap)
        elif args.command == "paper":
            paper_main(args.scenario, args.json)
        elif args.command == "compare":
            compare_main(args.scenario, args.out, not args.no_plots, args.json, args.law,
                         args.controllers)
        elif args.command == "check":
            check_main(args.scenario, args.json)
        elif args.command == "margins":
            margins_main(args.scenario, args.motor_tau, args.json, args.delay_ms,
                         args.motor_tau_ms, args.out, not args.no_plots)
        elif args.command == "launch":
            launch_main(args)
        elif args.command == "tune":
            tune_main(args.scenario, args.channel, args.wo, args.wc, args.trials, args.seed,
                      args.workers, args.executor, args.scheduler, args.out, args.json,
                      args.robustness, args.duration, args.batch, args.pm_min)
        elif args.command == "agent":
            return agent_main(args)
        elif args.command == "certs":
            certs_main(args.dir, args.drones, args.days, args.passwords, args.force,
                       args.shards)
        elif args.command == "steer":
            steer_main(args)
        elif args.command == "scenarios":
            scenarios_main()
        elif args.command == "warmup":
            warmup_main(args.scenario, args.parts)
        elif args.command == "gather":
            gather_main(args.run_dir, args.folders, not args.no_plots)
        elif args.command == "replay":
            replay_main(args.run_dir, args.host, args.port)
        elif args.command == "web":
            web_main(args)
        elif args.command == "render":
            render_main(args.run_dir, args.out, args.fps, args.speed, args.size)
        elif args.command == "export":
            export_main(args.run_dir, args.mcap or None, args.ros2, args.json)
    except (ScenarioError, CliError) as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return 2
    except DivergenceError as exc:  # a drone left its flight envelope
        print(f"swarm: {exc}", file=sys.stderr)
        return 3

    return 0


if __name__ == "__main__":
    sys.exit(main())
