"""``swarm launch --foxglove`` and ``--mcap``: a real-time launch streams the drones'
transforms on the Foxglove SDK's WebSocket server, as the protocol's own client
(``@foxglove/ws-protocol``, run by node from ``tests/foxglove_client``) receives them,
and records them to an MCAP file that decodes with its schemas."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import sys
import threading
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="the foxglove extra")
jsonschema = pytest.importorskip("jsonschema")
from mcap.reader import make_reader  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402

from swarm.analysis.rundir import read_run  # noqa: E402
from swarm.scenario import load_scenario, scenario_to_toml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLIENT = ROOT / "tests" / "foxglove_client"
pytestmark = [
    pytest.mark.network,  # a launch over Zenoh on loopback, and the Foxglove server
    pytest.mark.skipif(shutil.which("node") is None or not (CLIENT / "node_modules").is_dir(),
                       reason="the Foxglove protocol's client needs node and "
                              "`npm ci --prefix tests/foxglove_client` (.ci/run does it)"),
]


def test_a_launch_streams_transforms_to_a_foxglove_client_and_records_them(
        tmp_path: Path) -> None:
    s = replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=6.0,
                comm_hz=25.0)
    path = tmp_path / "s.toml"
    path.write_text(scenario_to_toml(s))
    launch = subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", "launch", str(path), "--foxglove", "0", "--mcap",
         str(tmp_path / "live.mcap"), "--out", str(tmp_path / "run"), "--no-plots"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    killer = threading.Timer(300.0, launch.kill)  # (a cold cache compiles first)
    killer.start()
    lines: list[str] = []
    try:
        assert launch.stdout is not None
        for line in launch.stdout:
            lines.append(line)
            if m := re.search(r"foxglove: (ws://127\.0\.0\.1:\d+)", line):
                url = m[1]
                break
        else:
            raise AssertionError("".join(lines))
        lead = s.formation.leader
        client = subprocess.run(["node", str(CLIENT / "subscribe.mjs"), url, "20", "/tf",
                                 f"/drone_{lead}/series"], capture_output=True, text=True,
                                timeout=120)
        rest = launch.communicate(timeout=120)[0]
    finally:
        killer.cancel()
        if launch.poll() is None:
            launch.kill()
    assert launch.returncode == 0, "".join(lines) + rest
    assert client.returncode == 0, client.stdout + client.stderr
    said = [json.loads(x) for x in client.stdout.splitlines()]
    channels = {c["topic"]: c for c in said if c["kind"] == "channel"}
    assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    schema = SimpleNamespace(id=1, name=channels["/tf"]["schemaName"], encoding="protobuf",
                             data=base64.b64decode(channels["/tf"]["schema"]))
    decode = DecoderFactory().decoder_for("protobuf", schema)
    tfs = [decode(base64.b64decode(m["data"])) for m in said
           if m["kind"] == "message" and m["topic"] == "/tf"]
    assert len(tfs) == 20
    frames = {tr.child_frame_id for msg in tfs for tr in msg.transforms}
    assert frames <= {f"drone_{d}" for d in s.drone_ids} and len(frames) >= 2
    assert all(tr.parent_frame_id == "world" for msg in tfs for tr in msg.transforms)
    spec = json.loads(channels[f"/drone_{lead}/series"]["schema"])
    series = [json.loads(base64.b64decode(m["data"])) for m in said
              if m["kind"] == "message" and m["topic"] == f"/drone_{lead}/series"]
    for obj in series:
        jsonschema.validate(obj, spec)
    assert len(series) == 20 and all(o["leader"] for o in series)

    # the recording: every pose where the run's trajectory has the drone at that time
    run = read_run(tmp_path / "run")
    t, ids = run.arrays["t"], list(run.arrays["drone_ids"])
    with (tmp_path / "live.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        epoch = int(next(m for m in reader.iter_metadata()
                         if m.name == "swarm.run").metadata["epoch_ns"])
        poses: dict[str, list] = {}
        for _, channel, message, pose in reader.iter_decoded_messages(
                topics=[f"/drone_{d}/pose" for d in s.drone_ids]):
            poses.setdefault(channel.topic, []).append((message.log_time, pose))
    assert set(poses) == {f"/drone_{d}/pose" for d in s.drone_ids}
    for topic, got in poses.items():
        j = ids.index(int(topic.split("/")[1].split("_")[1]))
        assert len(got) >= 0.8 * s.duration_s * s.comm_hz  # (monitor copies, up to 60 Hz)
        # (the last state, at the end of the run, has no logged row)
        got = [(lt, p) for lt, p in got if (lt - epoch) / 1e9 <= t[-1] + 1e-9]
        sim_t = np.array([(lt - epoch) / 1e9 for lt, _ in got])
        rows = np.searchsorted(t, sim_t - 1e-6)
        assert np.allclose(t[rows], sim_t, atol=1e-6)  # (each at a logged time)
        xyz = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                        for _, p in got])
        # (a state is the drone's at its tick; the log row there is one 1 ms step on)
        np.testing.assert_allclose(xyz, run.arrays["state"][rows, j, 0:3], atol=2e-3)
