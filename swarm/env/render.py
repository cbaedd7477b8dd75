"""A top view of a formation drawn with numpy alone: ``(H, W, 3)`` uint8.

The picture is the scenario's volume seen from above (x to the right, y up): the slots
of the plan as grey rings, the graph's edges between live drones as thin lines, each
drone as a disc (the leader dark blue, followers blue, a terminated drone a red cross)
with a short tick along its heading.
"""

from __future__ import annotations

import numpy as np

WHITE = (255, 255, 255)
GREY = (170, 170, 170)
EDGE = (200, 215, 235)
LEADER = (20, 40, 140)
FOLLOWER = (40, 110, 230)
DEAD = (210, 30, 30)


def top_view(x: np.ndarray, slots: np.ndarray, alive: np.ndarray, edges: np.ndarray,
             leader: int, lo: np.ndarray, hi: np.ndarray, size: int = 400) -> np.ndarray:
    """One frame.

    Args:
        x: ``(N, 12)`` the drones' states (NaN rows are skipped).
        slots: ``(N, 3)`` the slots on the plan [m].
        alive: ``(N,)`` which drones are still flying.
        edges: ``(N, N)`` bool, whom each drone exchanges states with.
        leader: the leader's index (-1: none).
        lo, hi: ``(3,)`` the volume [m]; its x-y box fills the frame.
        size: the frame's longer side [px].
    """
    ext = np.maximum(hi[0:2] - lo[0:2], 1e-6)
    scale = (size - 20) / float(ext.max())  # [px/m]
    w, h = (np.ceil(ext * scale).astype(int) + 20).tolist()
    img = np.full((h, w, 3), WHITE, dtype=np.uint8)

    def px(p: np.ndarray) -> np.ndarray:
        """Pixel (column, row) of world points ``(..., 2)``."""
        col = 10 + (p[..., 0] - lo[0]) * scale
        row = h - 10 - (p[..., 1] - lo[1]) * scale
        return np.stack([col, row], axis=-1)

    ok = np.isfinite(x[:, 0:2]).all(axis=1)
    where = px(np.nan_to_num(x[:, 0:2]))
    for i, j in zip(*np.nonzero(np.triu(edges | edges.T)), strict=True):
        if alive[i] and alive[j]:
            _line(img, where[i], where[j], EDGE)
    for s in px(slots[:, 0:2]):
        _disc(img, s, 6.0, GREY)
        _disc(img, s, 4.0, WHITE)
    r = max(3.0, min(8.0, 0.25 * scale))
    for i in np.flatnonzero(ok):
        c = where[i]
        if not alive[i]:
            d = np.array([r, r])
            _line(img, c - d, c + d, DEAD)
            _line(img, c + d * [1, -1], c - d * [1, -1], DEAD)
            continue
        _disc(img, c, r, LEADER if i == leader else FOLLOWER)
        psi = x[i, 8]
        _line(img, c, c + 2.0 * r * np.array([np.cos(psi), -np.sin(psi)]), LEADER)
    return img


def _disc(img: np.ndarray, c: np.ndarray, r: float, colour: tuple[int, int, int]) -> None:
    h, w = img.shape[:2]
    c0, c1 = int(max(0, np.floor(c[0] - r))), int(min(w, np.ceil(c[0] + r) + 1))
    r0, r1 = int(max(0, np.floor(c[1] - r))), int(min(h, np.ceil(c[1] + r) + 1))
    if c0 >= c1 or r0 >= r1:
        return
    yy, xx = np.mgrid[r0:r1, c0:c1]
    inside = (xx - c[0]) ** 2 + (yy - c[1]) ** 2 <= r * r
    img[r0:r1, c0:c1][inside] = colour


def _line(img: np.ndarray, a: np.ndarray, b: np.ndarray, colour: tuple[int, int, int]) -> None:
    h, w = img.shape[:2]
    n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1]), 1.0)) + 1
    t = np.linspace(0.0, 1.0, min(n, 4 * (h + w)))
    cols = np.rint(a[0] + (b[0] - a[0]) * t).astype(int)
    rows = np.rint(a[1] + (b[1] - a[1]) * t).astype(int)
    keep = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    img[rows[keep], cols[keep]] = colour
