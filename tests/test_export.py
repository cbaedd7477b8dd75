"""``swarm export --mcap``: a run, and a compare directory, round trip through the
``mcap`` reader; every message decodes with its schema (Foxglove's protobuf, JSON
schema, and with ``--ros2`` CDR), its counts are the logged rows, its times ``t``, its
positions ``trajectory.npz``'s."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="the foxglove extra")
jsonschema = pytest.importorskip("jsonschema")
from mcap.decoder import DecoderFactory as McapDecoderFactory  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders  # noqa: E402
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders  # noqa: E402

from swarm import actions  # noqa: E402
from swarm.analysis.export import NS, ExportError, export_mcap  # noqa: E402
from swarm.analysis.report import write_run  # noqa: E402
from swarm.analysis.rundir import read_run  # noqa: E402
from swarm.engine.sim import simulate  # noqa: E402
from swarm.scenario import load_scenario, scenario_to_toml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
WALL0 = 1_800_000_000.25  # the start event's wall clock [s] (the file's epoch)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """triangle_wind, 3 s at a log rate not shipped, its last drone lost at 1.5 s."""
    out = tmp_path_factory.mktemp("export") / "run"
    s = replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=3.0,
                log_hz=40.0)
    lose = actions.lose(int(1.5 * s.comm_hz), s.drone_ids[-1])
    flown = actions.amend(s, [lose])
    result = simulate(flown)
    result.events = [{"t": 0.0, "wall": WALL0, "kind": "start", "detail": "a test"},
                     *result.events]
    write_run(result, out, plots=False)
    (out / "scenario.toml").write_text(scenario_to_toml(flown))
    return out


class JsonDecoders(McapDecoderFactory):
    """JSON messages, each checked against its channel's JSON schema."""

    def decoder_for(self, message_encoding: str, schema: object):
        if message_encoding != "json" or getattr(schema, "encoding", None) != "jsonschema":
            return None
        spec = json.loads(schema.data)  # type: ignore[attr-defined]

        def decode(data: bytes) -> object:
            obj = json.loads(data)
            jsonschema.validate(obj, spec)
            return obj
        return decode


def _decoded(path: Path) -> dict[str, list[tuple[int, object]]]:
    """{topic: [(log time, decoded)]}: protobuf by the file's descriptors, JSON by its
    schema; a message no factory decodes fails the test."""
    out: dict[str, list[tuple[int, object]]] = {}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoders(), JsonDecoders()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def test_a_run_round_trips_through_mcap(run_dir: Path, tmp_path: Path) -> None:
    info = export_mcap(run_dir, tmp_path / "run.mcap")
    run = read_run(run_dir)
    t, ids = run.arrays["t"], run.arrays["drone_ids"]
    state, alive = run.arrays["state"], run.arrays["alive"] & np.isfinite(
        run.arrays["state"][:, :, 0])
    epoch = round(WALL0 * NS)
    assert info["epoch_ns"] == epoch
    stamps = [epoch + round(x * NS) for x in t]
    assert not alive[:, -1].all() and alive[:, -1].any()  # (the lost drone's rows end)

    with (tmp_path / "run.mcap").open("rb") as f:
        reader = make_reader(f)
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    proto = json_topics = _decoded(tmp_path / "run.mcap")
    assert sum(len(v) for v in proto.values()) == info["messages"]
    assert {k: len(v) for k, v in proto.items()} == info["topics"]

    tf = proto["/tf"]
    assert [lt for lt, _ in tf] == stamps
    for j, d in enumerate(ids):
        poses = proto[f"/drone_{d}/pose"]
        rows = np.flatnonzero(alive[:, j])
        assert len(poses) == len(rows) == info["topics"][f"/drone_{d}/pose"]
        assert [lt for lt, _ in poses] == [stamps[k] for k in rows]
        got = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                        for _, p in poses])
        np.testing.assert_allclose(got, state[rows, j, 0:3], rtol=0, atol=1e-6)
        q = np.array([[p.pose.orientation.w, p.pose.orientation.x, p.pose.orientation.y,
                       p.pose.orientation.z] for _, p in poses])
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
        series = json_topics[f"/drone_{d}/series"]
        assert [lt for lt, _ in series] == stamps
        assert [o["alive"] for _, o in series] == alive[:, j].tolist()
        xs = np.array([o["position"]["x"] if o["position"]["x"] is not None else np.nan
                       for _, o in series])
        np.testing.assert_allclose(xs, state[:, j, 0], atol=1e-9, equal_nan=True)
        rotor = np.array([o["rotor_speed_rad_s"] for _, o in series if o["alive"]])
        np.testing.assert_allclose(rotor, run.arrays["rotor_speed"][alive[:, j], j], atol=1e-9)
    # the transforms name the drones alive at each sample, at their positions
    k = len(t) - 1
    last = {tr.child_frame_id: tr.translation.x for tr in tf[k][1].transforms}
    assert set(last) == {f"drone_{d}" for j, d in enumerate(ids) if alive[k, j]}
    # the swarm's series: the leader's own formation error is zero, RMS over followers
    lead = [o for _, o in json_topics[f"/drone_{run.manifest['leader']}/series"]]
    assert all(o["formation_error_m"] == 0.0 for o in lead if o["leader"])
    assert len(json_topics["/swarm/series"]) == len(t)
    # the events as logs, the loss a warning; the scene at most SCENE_HZ
    logs = [m for _, m in proto["/events"]]
    assert any("drone_lost" in m.message for m in logs)
    assert 0 < len(proto["/scene"]) <= len(t)
    first = proto["/scene"][0][1].entities
    assert {e.id for e in first} == {"drones", "edges"}
    assert attachments["scenario.toml"] == (run_dir / "scenario.toml").read_bytes()
    assert json.loads(attachments["manifest.json"]) == run.manifest
    assert metadata["swarm.run"]["epoch_ns"] == str(epoch)


@pytest.mark.slow  # (it starts a swarm process: not the fast loop's)
def test_a_compare_directory_puts_each_controller_under_its_prefix(tmp_path: Path) -> None:
    s = replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=2.0)
    path = tmp_path / "s.toml"
    path.write_text(scenario_to_toml(s))
    out = subprocess.run([sys.executable, "-m", "swarm.cli", "compare", str(path), "--out",
                          str(tmp_path / "cmp"), "--no-plots"], cwd=ROOT, capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stderr
    info = export_mcap(tmp_path / "cmp", tmp_path / "cmp.mcap")
    prefixes = {topic.split("/")[1] for topic in info["topics"]}
    subs = {p.name for p in (tmp_path / "cmp").iterdir() if (p / "trajectory.npz").exists()}
    assert prefixes == subs and len(subs) >= 2
    proto = _decoded(tmp_path / "cmp.mcap")
    for sub in subs:
        run = read_run(tmp_path / "cmp" / sub)
        assert len(proto[f"/{sub}/tf"]) == len(run.arrays["t"])
        d = int(run.arrays["drone_ids"][1])
        got = np.array([p.pose.position.z for _, p in proto[f"/{sub}/drone_{d}/pose"]])
        np.testing.assert_allclose(got, run.arrays["state"][:, 1, 2], atol=1e-6)
    # one clock: every run's first transform at the same log time
    assert len({proto[f"/{sub}/tf"][0][0] for sub in subs}) == 1


def test_ros2_messages_decode_with_their_definitions(run_dir: Path, tmp_path: Path) -> None:
    info = export_mcap(run_dir, tmp_path / "ros2.mcap", ros2=True)
    run = read_run(run_dir)
    state = run.arrays["state"]
    alive = run.arrays["alive"] & np.isfinite(state[:, :, 0])
    got: dict[str, list] = {}
    with (tmp_path / "ros2.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[Ros2Decoders()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            got.setdefault(channel.topic, []).append((schema.name, message.log_time, decoded))
    assert sum(len(v) for v in got.values()) == info["messages"]
    assert {n for n, _, _ in got["/tf"]} == {"tf2_msgs/msg/TFMessage"}
    assert len(got["/tf"]) == len(run.arrays["t"])
    for j, d in enumerate(run.arrays["drone_ids"]):
        rows = np.flatnonzero(alive[:, j])
        poses = got[f"/drone_{d}/pose"]
        assert {n for n, _, _ in poses} == {"geometry_msgs/msg/PoseStamped"}
        xyz = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                        for _, _, m in poses])
        np.testing.assert_allclose(xyz, state[rows, j, 0:3], atol=1e-9)
        stamps = [m.header.stamp.sec * NS + m.header.stamp.nanosec for _, _, m in poses]
        assert stamps == [lt for _, lt, _ in poses]
        odom = got[f"/drone_{d}/odom"]
        assert {n for n, _, _ in odom} == {"nav_msgs/msg/Odometry"}
        v = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z]
                      for _, _, m in odom])
        # (the body frame turns the velocity, it does not stretch it)
        np.testing.assert_allclose(np.linalg.norm(v, axis=1),
                                   np.linalg.norm(state[rows, j, 3:6], axis=1), atol=1e-9)


def test_export_refuses_what_is_not_a_run_and_leaves_no_file(tmp_path: Path,
                                                             monkeypatch) -> None:
    (tmp_path / "notes").mkdir()
    out = subprocess.run([sys.executable, "-m", "swarm.cli", "export", str(tmp_path / "notes"),
                          "--mcap", str(tmp_path / "x.mcap")], cwd=ROOT, capture_output=True,
                         text=True)
    assert out.returncode == 2 and "not a run directory" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == [tmp_path / "notes"]
    monkeypatch.setitem(sys.modules, "foxglove", None)  # (as if the extra were missing)
    from swarm.analysis import export

    with pytest.raises(ExportError, match=r"pip install 'ladrc-swarm\[foxglove\]'"):
        export.foxglove_sdk()


def test_the_shipped_foxglove_layout_plots_what_an_export_writes(run_dir: Path,
                                                                  tmp_path: Path) -> None:
    """Every panel of web/foxglove-layout.json is in its layout tree, and each plotted
    path names a topic and a field of a triangle's export (ids 0, 1, 2)."""
    import re

    layout = json.loads((ROOT / "web" / "foxglove-layout.json").read_text())
    panels = set(layout["configById"])

    def leaves(node: object) -> set[str]:
        return ({node} if isinstance(node, str)
                else leaves(node["first"]) | leaves(node["second"]))  # type: ignore[index]
    assert leaves(layout["layout"]) == panels
    export_mcap(run_dir, tmp_path / "run.mcap")
    got = _decoded(tmp_path / "run.mcap")
    three_d = next(c for k, c in layout["configById"].items() if k.startswith("3D!"))
    assert set(three_d["topics"]) <= set(got)
    paths = [p["value"] for k, c in layout["configById"].items() if k.startswith("Plot!")
             for p in c["paths"]]
    assert len(paths) >= 8
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic in got, path
        value = got[topic][0][1]
        for part in re.findall(r"[^.\[\]]+", field):
            value = value[int(part)] if part.isdigit() else value[part]  # type: ignore[index]
        assert value is None or isinstance(value, int | float), path


@pytest.mark.slow  # (it starts a swarm process: not the fast loop's)
def test_swarm_run_mcap_writes_the_export_of_the_run(tmp_path: Path) -> None:
    s = replace(load_scenario(ROOT / "scenarios" / "triangle_wind.toml"), duration_s=1.0)
    path = tmp_path / "s.toml"
    path.write_text(scenario_to_toml(s))
    out = subprocess.run([sys.executable, "-m", "swarm.cli", "run", str(path), "--out",
                          str(tmp_path / "run"), "--no-plots", "--mcap",
                          str(tmp_path / "run.mcap")], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert f"{tmp_path / 'run.mcap'}: " in out.stdout
    got = _decoded(tmp_path / "run.mcap")
    assert len(got["/tf"]) == len(read_run(tmp_path / "run").arrays["t"])


def test_a_wind_arrow_turns_x_onto_the_wind() -> None:
    """The scene's arrows are +x turned by ``_towards(d)``: the turn takes +x onto ``d``
    for any unit ``d``, -x included."""
    from swarm.analysis.export import _towards

    def turn(q: np.ndarray, v: np.ndarray) -> np.ndarray:  # q v q*, q = (w, x, y, z)
        w, u = q[0], q[1:]
        return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)

    rng = np.random.default_rng(7)
    dirs = [*rng.normal(size=(200, 3)), np.array([-1.0, 0.0, 0.0]), np.array([1.0, 0, 0])]
    for d in dirs:
        d = d / np.linalg.norm(d)
        q = np.array(_towards(d))
        assert np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(turn(q, np.array([1.0, 0.0, 0.0])), d, atol=1e-9)
