"""``swarm render``: a run or a compare directory as a video (MP4) or a GIF, for papers
and README images, from the replay view's own sources (:mod:`web.replay`): the same
drones, colours, formation edges, leader, trails and wind arrows, drawn with
matplotlib (Agg, no display) and encoded by imageio (its ffmpeg plugin, imageio-ffmpeg,
for MP4; Pillow for GIF), not by code of ours. They are the ``render`` extra.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from web.replay import CompareSource, ReplaySource, load_source
from web.scene import COMPARE_COLORS, DEAD_COLOR, EDGE_COLOR, PALETTE, WIND_COLOR

FORMATS = (".mp4", ".gif")
TRAIL_S = 10.0  # trails as long as the live view's [s]
WIND_SCALE = 0.3  # arrow length per air speed [m per m/s]


class RenderError(RuntimeError):
    """What cannot be rendered, in one line (a missing extra, a bad output name)."""


def _imageio() -> Any:
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise RenderError("swarm render needs the render extra: "
                          "pip install 'ladrc-swarm[render]'") from None
    return imageio


def render(run_dir: str | Path, out: str | Path, fps: float = 20.0, speed: float = 1.0,
           size: tuple[int, int] = (960, 540)) -> dict[str, Any]:
    """Render ``run_dir`` (a run, or a ``swarm compare`` directory: one panel per
    controller) into ``out`` (``.mp4`` or ``.gif``): one frame every ``speed / fps``
    simulated seconds, ``size`` pixels (width, height; even, for H.264).

    The file is written under a temporary name and renamed when whole.

    Returns:
        ``{"frames", "fps", "size", "duration_s", "out"}``.

    Raises:
        RenderError: a missing extra, an output that is neither ``.mp4`` nor ``.gif``,
            a bad fps, speed or size.
        FileNotFoundError: ``run_dir`` is not a run.
    """
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise RenderError(f"--out: {out.name}: expected a name ending in "
                          f"{' or '.join(FORMATS)}")
    if not (fps > 0 and speed > 0):
        raise RenderError(f"--fps and --speed must be > 0, got {fps:g} and {speed:g}")
    w, h = size
    if w < 64 or h < 64 or w % 2 or h % 2:
        raise RenderError(f"--size: {w}x{h}: width and height must be even and >= 64")
    imageio = _imageio()
    source = load_source(run_dir)
    panels = source.sources if isinstance(source, CompareSource) else [source]
    names: list[str | None] = (list(source.runs) if isinstance(source, CompareSource)
                               else [None])
    times = np.arange(source.t_start, source.t_end + 1e-9, speed / fps)
    scene = _Scene(panels, names, (w, h))
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}-", suffix=out.suffix, dir=out.parent)
    os.close(fd)
    try:
        if out.suffix.lower() == ".mp4":
            writer = imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264",
                                        macro_block_size=2, quality=7)
        else:
            writer = imageio.get_writer(tmp, format="GIF", duration=1.0 / fps, loop=0)
        with writer:
            for t in times:
                writer.append_data(scene.draw(float(t)))
        os.replace(tmp, out)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return {"frames": len(times), "fps": fps, "size": [w, h],
            "duration_s": float(source.t_end - source.t_start), "out": str(out)}


class _Scene:
    """A matplotlib figure with one 3-D panel per source, redrawn per frame."""

    def __init__(self, sources: list[ReplaySource], names: list[str | None],
                 size: tuple[int, int]) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.sources, self.names = sources, names
        dpi = 100
        self.fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.fig.subplots_adjust(left=0.0, right=1.0, bottom=0.02, top=0.94)
        cols = math.ceil(math.sqrt(len(sources)))
        rows = math.ceil(len(sources) / cols)
        self.axes = [self.fig.add_subplot(rows, cols, k + 1, projection="3d")
                     for k in range(len(sources))]
        self.size = size
        # Fixed bounds per panel: the whole run's extent, so the camera does not jump.
        self.bounds = []
        for src in sources:
            p = src.state[..., 0:3].reshape(-1, 3)
            p = p[np.isfinite(p).all(axis=1)]
            lo, hi = p.min(axis=0) - 1.0, p.max(axis=0) + 1.0
            mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1.0)
            self.bounds.append((mid - half, mid + half))

    def draw(self, t: float) -> np.ndarray:
        """The frame at simulated time ``t`` as ``(H, W, 3)`` uint8."""
        for k, (src, ax) in enumerate(zip(self.sources, self.axes, strict=True)):
            ax.cla()
            lo, hi = self.bounds[k]
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_zlim(lo[2], hi[2])
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_zlabel("z [m]")
            frame = src.frame(t)
            ids = [int(i) for i in frame.drone_ids]
            pos = frame.positions
            trails = src.history(t, TRAIL_S, max_points=100)
            for a, b in src.edges:
                if a in ids and b in ids:
                    pa, pb = pos[ids.index(a)], pos[ids.index(b)]
                    ax.plot(*zip(pa, pb, strict=True), color=_rgb(EDGE_COLOR), lw=1.0)
            for j, d in enumerate(ids):
                if not np.isfinite(pos[j]).all():
                    continue
                base = (COMPARE_COLORS[k % len(COMPARE_COLORS)] if len(self.sources) > 1
                        else PALETTE[j % len(PALETTE)])
                color = _rgb(base if frame.alive[j] else DEAD_COLOR)
                trail = trails.positions[:, j]
                ax.plot(*trail[np.isfinite(trail).all(axis=1)].T, color=color, lw=0.8,
                        alpha=0.6)
                lead = d == frame.leader
                ax.scatter(*pos[j], color=color, s=60 if lead else 30,
                           marker="*" if lead else "o", depthshade=False)
                wind = frame.wind[j]
                if src.has_wind and np.isfinite(wind).all() and np.any(wind):
                    ax.quiver(*pos[j], *(WIND_SCALE * wind), color=_rgb(WIND_COLOR), lw=1.0)
            title = f"t = {t:5.2f} s"
            if self.names[k]:
                title = f"{self.names[k]}   {title}"
            ax.set_title(title, fontsize=9)
        self.canvas.draw()
        buf = np.asarray(self.canvas.buffer_rgba())[..., :3]
        return np.ascontiguousarray(buf[: self.size[1], : self.size[0]])


def _rgb(c: tuple[int, int, int]) -> tuple[float, float, float]:
    return (c[0] / 255, c[1] / 255, c[2] / 255)
