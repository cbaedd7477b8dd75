"""Reference trajectories: every derivative column is the derivative of the one before.

The checks differentiate the rows by central differences on a fine grid; a waypoint
path must moreover be flyable (continuous velocity, bounded acceleration), start and
end at rest, and pass close to its waypoints. The leader's detours off the plan
(:mod:`swarm.formation.detour`) are held to the same checks, and to their closed form.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from swarm.formation import detour
from swarm.formation.trajectory import N_TRAJ, T_HEADING, evaluate, waypoint_blends
from swarm.scenario import Detour, ScenarioError, Trajectory, parse_scenario

DT_S = 1e-3  # grid step of the finite differences [s]
# A central difference errs by f''' dt^2 / 6 (~1e-7 of the peak here); 1e-3 of the
# derivative's peak leaves room for the sharpest corners, yet a 10 % error is 100x it.
RTOL = 1e-3
ATOL = 1e-9  # floor for columns that are zero throughout (hover, world-fixed heading)
SKIP_STEPS = 3  # samples this close to a derivative's legitimate jump are left out

# 90 deg left, 150 deg left, a 0.5 m segment (its blends overlap), a vertical climb
# (the heading turns while the horizontal speed is zero), then a 3-D descent.
CORNERS = ((0.0, 0.0, 5.0), (10.0, 0.0, 5.0), (10.0, 8.0, 5.0), (7.0, 2.804, 5.0),
           (6.5, 2.804, 5.0), (6.5, 2.804, 9.0), (0.0, -3.0, 7.0))
# Long segments: no two blends overlap, so |a| <= accel_mps2 (90 and 150 deg turns, a
# vertical and a 3-D segment).
SPACIOUS = ((0.0, 0.0, 5.0), (12.0, 0.0, 5.0), (12.0, 12.0, 5.0), (4.0, -1.856, 5.0),
            (4.0, -1.856, 12.0), (-6.0, 4.0, 8.0))

WAYPOINTS = Trajectory(kind="waypoints", waypoints_m=CORNERS, speed_mps=2.0, accel_mps2=2.0,
                       start_s=1.0)
PATHS = {
    "hover": Trajectory(kind="hover", yaw_rad=0.7),
    "waypoints": WAYPOINTS,
    "waypoints_spacious": Trajectory(kind="waypoints", waypoints_m=SPACIOUS, speed_mps=2.0,
                                     accel_mps2=1.5, start_s=2.0),
    "circle": Trajectory(kind="circle", radius_m=5.0, period_s=20.0, start_s=2.0, ramp_s=4.0),
    "circle_start_0": Trajectory(kind="circle", radius_m=3.0, period_s=15.0, start_s=0.0,
                                 ramp_s=3.0),
    "lemniscate": Trajectory(kind="lemniscate", radius_m=6.0, period_s=30.0, start_s=1.0,
                             ramp_s=5.0),
}


def _blend_edges(traj: Trajectory) -> np.ndarray:
    """Where a waypoint path's jerk steps: each blend's start and end [s]."""
    b = waypoint_blends(traj)
    on = b.duration_s > 0
    c, d = b.centre_s[on], b.duration_s[on]
    return np.concatenate([c - 0.5 * d, c + 0.5 * d])


def _jumps(traj: Trajectory) -> np.ndarray:
    """Instants [s] where some derivative legitimately steps: a closed path's r'' (and
    heading acceleration) at start_s and at the ramp's end; a waypoint path's jerk (and
    so its heading acceleration) at every blend's ends."""
    if traj.kind == "waypoints":
        return _blend_edges(traj)
    if traj.kind == "hover":
        return np.zeros(0)
    return np.array([traj.start_s, traj.start_s + traj.ramp_s])


def _grid(traj: Trajectory) -> np.ndarray:
    """Times [s] from before the start to after the end (a lap and a half of a closed path)."""
    if traj.kind == "waypoints":
        end = waypoint_blends(traj).end_s
    else:
        end = traj.start_s + traj.ramp_s + 1.5 * traj.period_s
    return np.arange(-1.0, end + 1.0, DT_S)


def assert_derivative(t: np.ndarray, f: np.ndarray, df: np.ndarray, jumps: np.ndarray,
                      name: str) -> None:
    """Assert that ``df`` is the time derivative of ``f``.

    Args:
        t: ``(T,)`` evenly spaced times [s].
        f: ``(T,)`` or ``(T, d)`` the quantity.
        df: its claimed derivative, shaped like ``f``.
        jumps: instants [s] near which ``SKIP_STEPS`` samples are left out.
        name: what is checked, for the message.

    Raises:
        AssertionError: where the central difference differs from ``df`` by more than
            ``ATOL + RTOL * max |df|``.
    """
    dt = t[1] - t[0]
    fd = (f[2:] - f[:-2]) / (2.0 * dt)
    err = np.abs(fd - df[1:-1]).reshape(len(fd), -1).max(axis=1)
    tc = t[1:-1]
    keep = np.ones(len(tc), dtype=bool)
    for s in jumps:
        keep &= np.abs(tc - s) > SKIP_STEPS * dt
    tol = ATOL + RTOL * np.abs(df).max()
    worst = int(np.argmax(np.where(keep, err, -1.0)))
    assert err[worst] <= tol, (f"{name}: derivative off by {err[worst]:.3g} at "
                               f"t = {tc[worst]:.4f} s (tolerance {tol:.3g})")


@pytest.mark.parametrize("name", PATHS)
def test_columns_are_derivatives(name):
    traj = PATHS[name]
    t = _grid(traj)
    r = evaluate(traj, t)
    assert r.shape == (t.size, N_TRAJ) and np.isfinite(r).all()
    jumps = _jumps(traj)
    h = np.unwrap(r[:, T_HEADING])
    assert_derivative(t, r[:, 0:3], r[:, 3:6], jumps, f"{name} r'")
    assert_derivative(t, r[:, 3:6], r[:, 6:9], jumps, f"{name} r''")
    assert_derivative(t, h, r[:, T_HEADING + 1], jumps, f"{name} h'")
    assert_derivative(t, r[:, T_HEADING + 1], r[:, T_HEADING + 2], jumps, f"{name} h''")
    # Nothing in the columns themselves jumps: no step beyond a few times rate * dt.
    for x, dx in ((r[:, 0:3], r[:, 3:6]), (r[:, 3:6], r[:, 6:9]), (h, r[:, T_HEADING + 1])):
        assert np.abs(np.diff(x, axis=0)).max() <= 3.0 * DT_S * np.abs(dx).max() + 1e-12


@pytest.mark.parametrize("column, what", [(3, "velocity"), (6, "acceleration"),
                                          (T_HEADING + 1, "heading rate")])
def test_checker_rejects_a_10_percent_error(column, what):
    for name in ("circle", "waypoints"):
        traj = PATHS[name]
        t = _grid(traj)
        r = evaluate(traj, t)
        f = np.unwrap(r[:, T_HEADING]) if column == T_HEADING + 1 else r[:, column - 3]
        assert_derivative(t, f, r[:, column], _jumps(traj), what)  # the truth passes
        with pytest.raises(AssertionError, match="derivative off"):
            assert_derivative(t, f, 1.1 * r[:, column], _jumps(traj), what)


def test_hover_holds_its_point_and_yaw():
    r = evaluate(PATHS["hover"], np.linspace(-1.0, 10.0, 50))
    assert np.allclose(r[:, 0:3], PATHS["hover"].position_m)
    assert np.all(r[:, 3:9] == 0.0) and np.all(r[:, T_HEADING + 1:] == 0.0)
    assert np.allclose(r[:, T_HEADING], 0.7)


@pytest.mark.parametrize("name", ["waypoints", "waypoints_spacious"])
def test_waypoint_path_rests_before_start_and_ends_at_the_last_point(name):
    traj = PATHS[name]
    b = waypoint_blends(traj)
    pts = np.asarray(traj.waypoints_m)
    before = evaluate(traj, np.linspace(-5.0, traj.start_s, 200))
    assert np.all(before[:, 0:3] == pts[0]) and np.all(before[:, 3:9] == 0.0)
    after = evaluate(traj, np.linspace(b.end_s, b.end_s + 50.0, 200))
    assert np.all(after[:, 0:3] == pts[-1]) and np.all(after[:, 3:9] == 0.0)
    # The closed form itself arrives there (the clamp after end_s hides no jump).
    last = evaluate(traj, np.array([b.end_s - 1e-9]))[0]
    assert np.linalg.norm(last[0:3] - pts[-1]) < 1e-9 and np.linalg.norm(last[3:6]) < 1e-6
    # Just after start_s it has begun to move, along the first segment.
    moved = evaluate(traj, np.array([traj.start_s + 0.1]))[0]
    u0 = (pts[1] - pts[0]) / np.linalg.norm(pts[1] - pts[0])
    assert np.allclose(moved[3:6] / np.linalg.norm(moved[3:6]), u0)


def test_acceleration_within_the_limit_when_blends_do_not_overlap():
    traj = PATHS["waypoints_spacious"]
    b = waypoint_blends(traj)
    gaps = np.diff(b.centre_s) - 0.5 * (b.duration_s[:-1] + b.duration_s[1:])
    assert np.all(gaps > 0)  # the premise: no overlap
    r = evaluate(traj, _grid(traj))
    acc = np.linalg.norm(r[:, 6:9], axis=1)
    assert acc.max() <= traj.accel_mps2 * (1.0 + 1e-9)
    assert acc.max() >= 0.999 * traj.accel_mps2  # and the limit is used
    speed = np.linalg.norm(r[:, 3:6], axis=1)
    assert speed.max() <= traj.speed_mps * (1.0 + 1e-9)


def test_velocity_is_continuous_across_every_corner():
    for name in ("waypoints", "waypoints_spacious"):
        traj = PATHS[name]
        t = _grid(traj)
        v = evaluate(traj, t)[:, 3:6]
        # Two overlapping blends at most here, so |a| <= 2 accel.
        dv = np.linalg.norm(np.diff(v, axis=0), axis=1)
        assert dv.max() <= 2.0 * traj.accel_mps2 * DT_S * (1.0 + 1e-6), name


def test_passes_each_interior_waypoint_as_the_blend_predicts():
    traj = PATHS["waypoints_spacious"]
    b = waypoint_blends(traj)
    at = evaluate(traj, b.centre_s)[:, 0:3]
    miss = np.linalg.norm(at - b.points_m, axis=1)[1:-1]
    dv, tb = np.linalg.norm(b.dv_mps[1:-1], axis=1), b.duration_s[1:-1]
    # A symmetric smoothstep corner is closest to its waypoint at the centre, 3/32 dv Tb off.
    assert np.allclose(miss, 3.0 / 32.0 * dv * tb, rtol=1e-9, atol=1e-12)
    assert np.all(miss <= 0.5 * traj.speed_mps * tb)
    # ... and nowhere closer on a fine grid.
    p = evaluate(traj, _grid(traj))[:, 0:3]
    closest = np.linalg.norm(p[:, None] - b.points_m[None, 1:-1], axis=2).min(axis=0)
    assert np.all(closest >= miss - 1e-9) and np.all(closest <= miss + 1e-4)


def test_overlapping_blends_stay_continuous_and_exact_at_the_end():
    # A hairpin with a 0.3 m leg at 2 m/s: its two 90 deg blends (1.5 s each) overlap
    # and their accelerations add up along x.
    pts = ((0.0, 0.0, 5.0), (10.0, 0.0, 5.0), (10.0, 0.3, 5.0), (0.0, 0.3, 5.0))
    traj = Trajectory(kind="waypoints", waypoints_m=pts, speed_mps=2.0, accel_mps2=2.0)
    b = waypoint_blends(traj)
    gaps = np.diff(b.centre_s) - 0.5 * (b.duration_s[:-1] + b.duration_s[1:])
    assert gaps[1] < 0
    t = _grid(traj)
    r = evaluate(traj, t)
    assert_derivative(t, r[:, 0:3], r[:, 3:6], _jumps(traj), "hairpin r'")
    assert_derivative(t, r[:, 3:6], r[:, 6:9], _jumps(traj), "hairpin r''")
    acc = np.linalg.norm(r[:, 6:9], axis=1)
    # Documented: the limit may be exceeded, but by no more than the overlap count.
    assert acc.max() > 1.2 * traj.accel_mps2
    assert np.all(acc <= _active_blends(traj, t) * traj.accel_mps2 * (1.0 + 1e-9) + 1e-12)
    dv = np.linalg.norm(np.diff(r[:, 3:6], axis=0), axis=1)
    assert dv.max() <= acc.max() * DT_S * (1.0 + 1e-6)
    assert np.all(r[-1, 0:3] == pts[-1]) and np.all(r[-1, 3:9] == 0.0)


def test_overlap_never_moves_before_start_nor_after_end():
    # Up 1 m and straight back at 2 m/s with 1 m/s^2: the reversal's 6 s blend spans
    # both others, so it is the one that begins at start_s and ends last.
    pts = ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    traj = Trajectory(kind="waypoints", waypoints_m=pts, speed_mps=2.0, accel_mps2=1.0,
                      start_s=3.0)
    b = waypoint_blends(traj)
    assert np.argmin(b.centre_s - 0.5 * b.duration_s) == 1
    t = np.arange(0.0, b.end_s + 1.0, DT_S)
    r = evaluate(traj, t)
    assert np.all(r[t <= traj.start_s, 0:9] == evaluate(traj, np.zeros(1))[0, 0:9])
    assert np.all(r[t <= traj.start_s, 3:9] == 0.0)
    assert np.all(r[t >= b.end_s, 0:3] == pts[-1]) and np.all(r[t >= b.end_s, 3:9] == 0.0)
    near_end = evaluate(traj, np.array([b.end_s - 1e-9]))[0]
    assert np.linalg.norm(near_end[0:3] - pts[-1]) < 1e-9
    assert_derivative(t, r[:, 0:3], r[:, 3:6], _jumps(traj), "reversal r'")
    assert_derivative(t, r[:, 3:6], r[:, 6:9], _jumps(traj), "reversal r''")


def _active_blends(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """How many blends are under way at each time ``t (T,)``."""
    b = waypoint_blends(traj)
    c, d = b.centre_s[:, None], b.duration_s[:, None]
    return ((t >= c - 0.5 * d) & (t < c + 0.5 * d)).sum(axis=0)


def test_heading_turns_smoothly_over_a_vertical_climb():
    # With no turn-rate limit to widen it, the turn spans exactly the zero-speed time.
    traj = replace(PATHS["waypoints_spacious"], turn_rate_dps=1e4)
    b = waypoint_blends(traj)
    # Segment 3 is the climb: the heading goes from segment 2's to segment 4's while
    # the horizontal speed is zero, with its rate back at zero at both ends.
    t = np.linspace(b.centre_s[3], b.centre_s[5], 4001)
    r = evaluate(traj, t)
    h = np.unwrap(r[:, T_HEADING])
    turn = np.angle(np.exp(1j * (b.heading_rad[4] - b.heading_rad[2])))
    assert abs((h[-1] - h[0]) - turn) < 1e-9
    assert np.isclose(np.angle(np.exp(1j * (h[0] - b.heading_rad[2]))), 0.0)
    step = np.abs(np.diff(h)).max()
    assert step <= 3.0 * (t[1] - t[0]) * np.abs(r[:, T_HEADING + 1]).max()
    # It turns only while the horizontal speed is zero, and its rate starts and ends at 0.
    turning = np.abs(r[:, T_HEADING + 1]) > 1e-9
    assert np.all(np.hypot(r[turning, 3], r[turning, 4]) < 1e-9)
    assert abs(r[0, T_HEADING + 1]) < 1e-9 and abs(r[-1, T_HEADING + 1]) < 1e-9


def test_straight_and_repeated_waypoints_are_harmless():
    traj = Trajectory(kind="waypoints", speed_mps=1.0,
                      waypoints_m=((0, 0, 1), (1, 0, 1), (1, 0, 1), (3, 0, 1)))
    r = evaluate(traj, _grid(traj))
    assert np.all(r[:, T_HEADING] == 0.0) and np.all(r[:, T_HEADING + 1:] == 0.0)
    assert np.abs(r[:, 4:6]).max() == 0.0 and r[-1, 0] == 3.0
    still = Trajectory(kind="waypoints", waypoints_m=((1, 2, 3), (1, 2, 3)), yaw_rad=0.3)
    r = evaluate(still, np.linspace(-1.0, 5.0, 7))
    assert np.all(r[:, 0:3] == (1, 2, 3)) and np.all(r[:, 3:9] == 0.0)
    assert np.allclose(r[:, T_HEADING], 0.3)


def test_accel_limit_is_validated():
    with pytest.raises(ValueError, match=r"^accel_mps2: must be > 0, got 0"):
        Trajectory(accel_mps2=0)
    text = ('name = "t"\nduration_s = 1.0\n[[drone]]\nid = 0\n'
            '[trajectory]\naccel_mps2 = -1.0\n')
    with pytest.raises(ScenarioError, match=r"t\.toml: trajectory\.accel_mps2: must be > 0"):
        parse_scenario(text, "t.toml")


point = st.tuples(*(st.floats(-8.0, 8.0, allow_nan=False) for _ in range(3)))


@settings(max_examples=100, deadline=None)
@given(pts=st.lists(point, min_size=2, max_size=6),
       speed=st.floats(0.5, 4.0), accel=st.floats(0.5, 4.0))
def test_random_waypoint_paths_are_flyable(pts, speed, accel):
    traj = Trajectory(kind="waypoints", waypoints_m=tuple(pts), speed_mps=speed,
                      accel_mps2=accel)
    b = waypoint_blends(traj)
    # A blend must span many grid steps for a central difference to resolve it:
    # the error of r'' is (4/3) accel (dt / Tb)^2, under RTOL accel for Tb >= 0.1 s.
    assume(np.all((b.duration_s == 0) | (b.duration_s >= 0.1)))
    t = np.arange(-0.5, b.end_s + 0.5, 2e-3)
    r = evaluate(traj, t)
    assert np.isfinite(r).all()
    assert_derivative(t, r[:, 0:3], r[:, 3:6], _jumps(traj), "random r'")
    assert_derivative(t, r[:, 3:6], r[:, 6:9], _jumps(traj), "random r''")
    acc = np.linalg.norm(r[:, 6:9], axis=1)
    assert np.all(acc <= _active_blends(traj, t) * accel * (1.0 + 1e-9) + 1e-12)
    assert np.all(r[t >= b.end_s, 0:3] == b.points_m[-1])
    assert np.all(r[t <= 0.0, 0:3] == b.points_m[0])


@pytest.mark.parametrize("rate_dps", [5.0, 10.0, 40.0])
def test_the_heading_turns_no_faster_than_the_limit_and_follows_the_segments(rate_dps):
    # A path-frame formation turns with this heading: at most rate_dps at a corner, and
    # along each segment, away from its corners, the segment's own direction.
    traj = replace(PATHS["waypoints_spacious"], turn_rate_dps=rate_dps)
    b = waypoint_blends(traj)
    t = np.arange(0.0, b.end_s + 60.0, 1e-3)
    r = evaluate(traj, t)
    assert np.abs(r[:, T_HEADING + 1]).max() <= np.radians(rate_dps) * (1 + 1e-9)
    # Long enough after the first corner's turn (90 deg at rate_dps, 1.875x its minimum
    # time), the heading is segment 1's.
    k = np.flatnonzero(t >= b.centre_s[1] + 1.875 * 90.0 / rate_dps / 2 + 0.01)[0]
    if t[k] < b.centre_s[2] - 1.875 * 150.0 / rate_dps / 2:
        assert np.isclose(np.angle(np.exp(1j * (r[k, T_HEADING] - b.heading_rad[1]))), 0.0)


# ------------------------------------------------------------- the leader's detours

OUT_AND_BACK = Detour(start_s=1.0, duration_s=6.0, offset_m=(2.0, -1.0, 0.5), ramp_s=1.5)
DETOURS = {
    "out_and_back": (OUT_AND_BACK,),
    # Out and straight back: the second ramp starts as the first ends.
    "no_plateau": (Detour(start_s=0.0, duration_s=2.0, offset_m=(0.0, 3.0, 0.0), ramp_s=1.0),),
    # The second goes out while the first is still out, and comes back after it.
    "overlapping": (OUT_AND_BACK, Detour(start_s=3.0, duration_s=5.0, offset_m=(-1.0, 0.0, 2.0),
                                         ramp_s=2.0)),
}


def _ramp_ends(detours: tuple[Detour, ...]) -> np.ndarray:
    """Where a detour's jerk steps: both ends of both its ramps [s]."""
    return np.array([x for d in detours for x in (
        d.start_s, d.start_s + d.ramp_s, d.start_s + d.duration_s - d.ramp_s,
        d.start_s + d.duration_s)])


def _detour_grid(detours: tuple[Detour, ...]) -> np.ndarray:
    """Times [s] from a second before the first detour to a second after the last."""
    return np.arange(-1.0, max(d.start_s + d.duration_s for d in detours) + 1.0, DT_S)


@pytest.mark.parametrize("name", DETOURS)
def test_detour_columns_are_derivatives(name):
    ds = DETOURS[name]
    t = _detour_grid(ds)
    r = detour.evaluate(ds, t)
    assert r.shape == (t.size, detour.N_DETOUR) and np.isfinite(r).all()
    p, v, a = r[:, detour.D_POS:detour.D_POS + 3], r[:, detour.D_VEL:detour.D_VEL + 3], \
        r[:, detour.D_ACC:detour.D_ACC + 3]
    assert_derivative(t, p, v, _ramp_ends(ds), f"{name} d'")
    assert_derivative(t, v, a, _ramp_ends(ds), f"{name} d''")
    # C2: nothing steps, not even the acceleration (only the jerk does, at the ramp ends,
    # by no more than its bound).
    for x, dx in ((p, v), (v, a)):
        assert np.abs(np.diff(x, axis=0)).max() <= 3.0 * DT_S * np.abs(dx).max()
    assert np.abs(np.diff(a, axis=0)).max() <= DT_S * detour.jerk_max(ds) * (1.0 + 1e-9)
    # Off the detours' spans the leader is on the plan, exactly.
    start, end = min(d.start_s for d in ds), max(d.start_s + d.duration_s for d in ds)
    assert np.all(r[(t <= start) | (t >= end)] == 0.0)


def test_a_detour_is_continuous_at_its_ramp_ends():
    d = OUT_AND_BACK
    off, ramp = np.asarray(d.offset_m), d.ramp_s
    eps = 1e-6  # [s] either side of a ramp's end
    # Either side the smoothstep is within 10 u^3, its rate 30 u^2 and its second
    # derivative 60 u of its value at the end (u = eps / ramp): position, velocity and
    # acceleration meet there.
    near = np.array([10.0 * (eps / ramp) ** 3, 30.0 * (eps / ramp) ** 2 / ramp,
                     60.0 * (eps / ramp) / ramp**2]) * np.linalg.norm(off) * 1.01 + 1e-14
    for end, level in zip(_ramp_ends((d,)), (0.0, 1.0, 1.0, 0.0), strict=True):
        r = detour.evaluate((d,), np.array([end - eps, end, end + eps]))
        # At the end itself: off the plan by 0 or by the whole offset, at rest.
        np.testing.assert_array_equal(r[1], np.concatenate([level * off, np.zeros(6)]))
        for side in (r[0], r[2]):
            gap = np.abs(side - r[1]).reshape(3, 3).max(axis=1)  # d, d', d''
            assert np.all(gap <= near), (end, gap, near)


def test_a_detour_flies_its_closed_form():
    d = OUT_AND_BACK
    off, ramp = np.asarray(d.offset_m), d.ramp_s
    t = _detour_grid((d,))
    r = detour.evaluate((d,), t)
    # Between the ramps: the whole offset, at rest.
    out = (t >= d.start_s + ramp) & (t <= d.start_s + d.duration_s - ramp)
    assert np.all(r[out, 0:3] == off) and np.all(r[out, 3:9] == 0.0)
    # Peak speed s'(1/2) = 30/16 at each ramp's middle; peak acceleration
    # s''((3 - sqrt 3) / 6) = 10 / sqrt 3, a sixth of the way in from either end.
    speed, accel = 1.875 * off / ramp, 10.0 / np.sqrt(3.0) * off / ramp**2
    mid = detour.evaluate((d,), np.array([d.start_s + 0.5 * ramp,
                                          d.start_s + d.duration_s - 0.5 * ramp]))
    np.testing.assert_allclose(mid[:, 3:6], [speed, -speed], rtol=1e-15)
    u = (3.0 - np.sqrt(3.0)) / 6.0
    peak = detour.evaluate((d,), np.array([d.start_s + u * ramp]))[0]
    np.testing.assert_allclose(peak[6:9], accel, rtol=1e-12)
    assert np.abs(r[:, 3:6]).max(axis=0) == pytest.approx(np.abs(speed), rel=1e-12)
    assert np.all(np.abs(r[:, 6:9]).max(axis=0) <= np.abs(accel) * (1.0 + 1e-12))


def test_detours_sum_and_a_row_is_the_same_alone_or_in_a_block():
    ds = DETOURS["overlapping"]
    t = _detour_grid(ds)
    both = detour.evaluate(ds, t)
    np.testing.assert_array_equal(both, detour.evaluate(ds[:1], t) + detour.evaluate(ds[1:], t))
    assert np.all(detour.evaluate((), t) == 0.0)
    # The engine evaluates one chunk's first tick at a time, or a block of them: the
    # same bits either way.
    some = t[:: len(t) // 97]
    alone = np.concatenate([detour.evaluate(ds, some[k:k + 1]) for k in range(some.size)])
    np.testing.assert_array_equal(alone, detour.evaluate(ds, some))
