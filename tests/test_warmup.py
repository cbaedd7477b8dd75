"""The kernels are loaded before anything waits on them (swarm.engine.warmup)."""

from __future__ import annotations

import io
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import pytest

from swarm.engine import warmup
from swarm.scenario import DroneSpec, Formation, load_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parent.parent


def test_ensure_says_it_compiles_only_the_first_time(tmp_path, monkeypatch):
    monkeypatch.setattr(warmup, "cache_folder", lambda: tmp_path)
    s = replace(load_scenario(ROOT / "scenarios" / "gust_only.toml"), duration_s=0.1)
    first, second = io.StringIO(), io.StringIO()
    warmup.ensure(["drone"], s, out=first)
    warmup.ensure(["drone"], s, out=second)
    lines = first.getvalue().splitlines()
    assert lines[0].startswith("swarm: compiling the flight kernels, once per install")
    assert lines[1].startswith(f"  {warmup.steps(s)['drone'].label} ... ")
    assert lines[2].startswith("  compiled in ")
    assert second.getvalue() == ""
    assert warmup.is_warm("drone") and not warmup.is_warm("engine")


def _diamond(tmp_path: Path, law: str) -> Path:
    """Four drones no shipped scenario has: a leader, two followers hearing it, a third
    hearing both (two talkers: the weighted sum)."""
    base = load_scenario(ROOT / "scenarios" / "triangle_wind.toml")
    offsets = [(0.0, 0.0, 0.0), (-1.0, 1.0, 0.0), (-1.0, -1.0, 0.0), (-2.0, 0.0, 0.0)]
    drones = tuple(DroneSpec(id=10 + k, offset_m=o, initial_position_m=tuple(
        a + b for a, b in zip(base.drones[0].initial_position_m, o, strict=True)))
        for k, o in enumerate(offsets))
    s = replace(base, name="diamond", duration_s=0.2, drones=drones, formation=Formation(
        leader=10, edges=((11, 10), (12, 10), (13, 11), (13, 12)), law=law))
    path = tmp_path / f"diamond_{law}.toml"
    path.write_text(scenario_to_toml(s))
    return path


# Counts the kernels a drone loads or compiles after warm_drone: none, in every role,
# after a leader's loss too (its successor leads).
PROBE = textwrap.dedent("""
    import sys
    from dataclasses import replace
    import numpy as np
    from numba.core import dispatcher
    from swarm.engine import warmup
    from swarm.formation.references import References
    from swarm.scenario import load_scenario
    from swarm.engine.sim import DroneSet
    from swarm.formation.steering import Steering
    from swarm.setpoints import Setpoint, SetpointKind

    s, coupling, kind = load_scenario(sys.argv[1]), sys.argv[2], sys.argv[3]
    kind = None if kind == "-" else kind
    warmup.warm_drone(s, coupling, kind)
    loaded = []  # a dispatcher compiles (or loads from the cache) only a new signature
    compile_ = dispatcher.Dispatcher.compile
    def counted(self, sig):
        loaded.append(self.py_func.__name__)
        return compile_(self, sig)
    dispatcher.Dispatcher.compile = counted
    n = len(s.drones)
    ctrl = s.controller if kind is None else replace(s.controller, kind=kind)
    for lose_leader in (False, True):
        for index in range(n):
            go = Setpoint(1, s.drone_ids[index], SetpointKind.POSITION, (1.0, 2.0, 3.0))
            refs = References(s, coupling, steering=Steering(s, [go]))  # (leader: steered)
            if lose_leader:
                refs.lose(s.leader_index)
                if index == s.leader_index:
                    continue
            one = DroneSet([s], [ctrl], rows=[(0, index)])
            kin = np.repeat(one.exchanged(), n, axis=0)
            heard = np.ones(n, dtype=np.bool_)
            heard[index - 1] = False  # (one talker missing: the held reference)
            for step in (0, s.comm_every):
                traj, mode, base = refs.row(index, step, s.comm_every, kin, heard)
                one.advance(traj[None], mode, base)
    print(sorted(set(loaded)))
""")


@pytest.mark.slow
@pytest.mark.parametrize(("law", "coupling", "kind"), [
    ("pva", "consensus", "-"), ("pv", "consensus", "pd"), ("pva", "decentralised", "smc")])
def test_after_warm_drone_no_role_loads_another_kernel(law, coupling, kind, tmp_path):
    done = subprocess.run([sys.executable, "-c", PROBE, str(_diamond(tmp_path, law)), coupling,
                           kind], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[]"
