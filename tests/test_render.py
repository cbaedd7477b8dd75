"""``swarm render``: a run and a compare directory as MP4 and GIF, checked by decoding
them (frame count and size); its refusals in one line; no partial file under the final
name."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from web import render as web_render

REPO = Path(__file__).resolve().parents[1]
iio = pytest.importorskip("imageio.v2", reason="the render extra (imageio) is not installed")

pytestmark = pytest.mark.slow  # (the fixtures fly runs in subprocesses)


def _decoded(path: Path) -> list[np.ndarray]:
    """Every frame of a video, decoded (ffmpeg for MP4, Pillow for GIF)."""
    fmt = "FFMPEG" if path.suffix == ".mp4" else "GIF"
    with iio.get_reader(path, format=fmt) as reader:
        return list(reader.iter_data())


def _expected_frames(run_dir: Path, fps: float, speed: float) -> int:
    from web.replay import load_source

    src = load_source(run_dir)
    return len(np.arange(src.t_start, src.t_end + 1e-9, speed / fps))


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_a_run_renders_to_a_video_that_decodes(swarm_run: Path, tmp_path: Path,
                                               suffix: str) -> None:
    if suffix == ".mp4":
        pytest.importorskip("imageio_ffmpeg", reason="MP4 needs imageio-ffmpeg (render extra)")
    out = tmp_path / f"run{suffix}"
    proc = subprocess.run([sys.executable, "-m", "swarm.cli", "render", str(swarm_run),
                           "--out", str(out), "--fps", "8", "--speed", "3",
                           "--size", "320x240"], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    n = _expected_frames(swarm_run, 8.0, 3.0)
    assert f"{n} frames, 320x240" in proc.stdout
    frames = _decoded(out)
    assert len(frames) == n
    assert all(f.shape[:2] == (240, 320) for f in frames)
    # the drones move: the first and the last frames differ
    assert np.abs(frames[0][..., :3].astype(float) - frames[-1][..., :3]).mean() > 0.5
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # (no temporary left)


def test_a_compare_directory_renders_one_panel_per_controller(
        swarm_compare: Path, tmp_path: Path) -> None:
    out = tmp_path / "cmp.gif"
    info = web_render.render(swarm_compare, out, fps=5.0, speed=1.0, size=(480, 360))
    frames = _decoded(out)
    assert len(frames) == info["frames"] == _expected_frames(swarm_compare, 5.0, 1.0)
    assert frames[0].shape[:2] == (360, 480)


def test_render_refuses_in_one_line_and_leaves_no_partial_file(
        swarm_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for args, says in [(["--out", str(tmp_path / "x.avi")], "expected a name ending in"),
                       (["--out", str(tmp_path / "x.gif"), "--size", "321x240"], "even"),
                       (["--out", str(tmp_path / "x.gif"), "--size", "big"], "WIDTHxHEIGHT")]:
        proc = subprocess.run([sys.executable, "-m", "swarm.cli", "render", str(swarm_run),
                               *args], cwd=REPO, capture_output=True, text=True)
        assert proc.returncode == 2 and says in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1  # one line, no traceback
    proc = subprocess.run([sys.executable, "-m", "swarm.cli", "render", str(tmp_path),
                           "--out", str(tmp_path / "x.gif")], cwd=REPO, capture_output=True,
                          text=True)
    assert proc.returncode == 2 and "not a run directory" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    # a render that fails half-way leaves nothing under the final name, nor a temporary
    calls = {"n": 0}
    draw = web_render._Scene.draw

    def failing(self: web_render._Scene, t: float) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] > 3:
            raise RuntimeError("disk full")
        return draw(self, t)

    monkeypatch.setattr(web_render._Scene, "draw", failing)
    out = tmp_path / "half" / "run.gif"
    with pytest.raises(RuntimeError, match="disk full"):
        web_render.render(swarm_run, out, fps=5.0)
    assert list(out.parent.iterdir()) == []


def test_a_missing_extra_says_which_to_install(monkeypatch: pytest.MonkeyPatch,
                                               swarm_run: Path, tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "imageio", None)
    monkeypatch.setitem(sys.modules, "imageio.v2", None)
    with pytest.raises(web_render.RenderError, match=r"pip install 'ladrc-swarm\[render\]'"):
        web_render.render(swarm_run, tmp_path / "x.mp4")
