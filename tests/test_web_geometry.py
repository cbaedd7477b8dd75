"""The web view's pure helpers (web/): the attitude quaternion, the error measures, the
drawn graph, the wind grid, colours and label sizes; no server, no browser."""

from __future__ import annotations

import math

import numpy as np
import pytest
import web_helpers as wh

from swarm.analysis.metrics import error_norm
from web.geometry import (
    LABEL_HEIGHT,
    LABEL_LIFT,
    default_edges,
    label_layout,
    quat_wxyz_from_euler,
    wind_grid,
)
from web.live import formation_errors_at
from web.model import swarm_rms
from web.scene import DEAD_COLOR, drone_color


def _rot(theta: float, phi: float, psi: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                              math.cos(psi), math.sin(psi))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def test_quaternion_is_zyx_euler() -> None:
    rng = np.random.default_rng(0)
    angles = rng.uniform(-math.pi, math.pi, size=(50, 3))
    q = quat_wxyz_from_euler(angles[:, 0], angles[:, 1], angles[:, 2])
    assert q.shape == (50, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    for (theta, phi, psi), qi in zip(angles, q, strict=True):
        np.testing.assert_allclose(_quat_to_matrix(qi), _rot(theta, phi, psi), atol=1e-12)


def test_tracking_error_and_rms_closed_form() -> None:
    pos = np.array([[3.0, 0, 0], [0, 4.0, 0], [1.0, 1.0, 1.0]])
    ref = np.array([[0.0, 0, 0], [0, 0, 0], [1.0, 1.0, 1.0]])
    e = error_norm(pos, ref)
    np.testing.assert_allclose(e, [3.0, 4.0, 0.0])
    assert swarm_rms(e) == pytest.approx(math.sqrt(25 / 3))
    # a dead drone is left out; if none is alive, all count
    assert swarm_rms(e, np.array([True, False, True])) == pytest.approx(math.sqrt(9 / 2))
    assert swarm_rms(e, np.zeros(3, bool)) == pytest.approx(math.sqrt(25 / 3))
    batch = swarm_rms(np.stack([e, 2 * e]), np.ones((2, 3), bool))
    np.testing.assert_allclose(batch, [math.sqrt(25 / 3), 2 * math.sqrt(25 / 3)])
    # NaN (a formation error that is undefined) never counts; all NaN gives NaN
    assert swarm_rms(np.array([3.0, np.nan, 4.0])) == pytest.approx(math.sqrt(25 / 2))
    assert np.isnan(swarm_rms(np.full(3, np.nan)))


def test_formation_errors_at_agrees_with_swarm_report() -> None:
    """The live view's formation error (leader given, drones in any order and subset)
    is swarm.analysis.report's, in the path frame, before and after a leader handover."""
    report = pytest.importorskip("swarm.analysis.report")
    scenario = wh.synthetic_scenario(duration=20.0)
    t = np.linspace(0.0, 10.0, 41)
    truth = wh.formation_at(t)
    pos = truth["state"][:, :, 0:3]
    alive = np.ones((len(t), 3), bool)
    alive[25:, 0] = False  # the leader is lost: its successor (the lowest id) leads
    leader = np.where(np.arange(len(t)) < 25, 0, 1)
    expect = report.formation_errors(scenario, t, pos, leader, alive)
    got = formation_errors_at(scenario, t, pos[:, ::-1], [2, 1, 0], leader)[:, ::-1]
    ok = alive
    np.testing.assert_allclose(got[ok], expect[ok], atol=1e-12)
    np.testing.assert_allclose(got[:25, 0], 0.0, atol=1e-12)  # the leader, then its successor
    np.testing.assert_allclose(got[25:, 1], 0.0, atol=1e-12)
    assert got[:25, 1].max() > 0.05  # the followers lag their slots: not trivially zero
    only = formation_errors_at(scenario, t, pos[:, 1:], [1, 2], np.zeros(len(t), int))
    assert np.isnan(only).all()  # the leader never heard: unknown


def test_default_edges_complete_then_chain() -> None:
    assert default_edges([0, 1, 2]) == [(0, 1), (0, 2), (1, 2)]
    assert len(default_edges(range(4))) == 6
    pos = np.array([[0.0, 0, 0], [4, 0, 0], [1, 0, 0], [3, 0, 0], [2, 0, 0]])
    assert default_edges([10, 11, 12, 13, 14], pos) == [(10, 12), (12, 14), (14, 13), (13, 11)]


def test_wind_grid_interpolates_the_drones_winds() -> None:
    pos = np.array([[0.0, 0, 2], [4, 0, 2], [0, 4, 2]])
    wind = np.array([[1.0, 0, 0], [0, 2, 0], [0, 0, 3]])
    np.testing.assert_allclose(wind_grid(pos, wind, pos), wind, atol=1e-6)
    same = wind_grid(pos, np.tile([2.0, -1.0, 0.0], (3, 1)), np.random.default_rng(1).
                     uniform(-5, 5, (20, 3)))
    np.testing.assert_allclose(same, np.tile([2.0, -1.0, 0.0], (20, 1)))


def test_drone_color_greys_out_the_dead() -> None:
    assert drone_color((1, 2, 3), True) == (1, 2, 3)
    assert drone_color((1, 2, 3), False) == DEAD_COLOR


def test_label_layout_scales_with_the_spacing() -> None:
    tri = np.array([[0.0, 0, 2], [1.5, 0, 2], [0, 2.0, 2]])
    h, lift = label_layout(tri, 1.6)
    assert h == pytest.approx(LABEL_HEIGHT * 1.5) and lift == pytest.approx(LABEL_LIFT * 1.5)
    # "d0 leader" beside "d1" (glyphs about 0.6 h wide), centred above drones 1.5 m apart
    assert 0.5 * 0.6 * h * (len("d0 leader") + len("d1")) < 1.5
    assert label_layout(np.vstack([tri, np.full((1, 3), np.nan)]), 1.6) == (h, lift)
    assert label_layout(tri * 0.1, 1.6)[0] == pytest.approx(0.04)  # floor: still legible
    assert label_layout(tri * 10, 1.6)[0] == pytest.approx(0.15 * 1.6)  # cap: the drawing
    assert label_layout(tri[:1], 1.6)[0] == pytest.approx(0.15 * 1.6)  # a lone drone
