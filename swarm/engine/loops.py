"""The engine's compiled loops: one drone's ticks (the wind, the test signal, the
reference, the flight controller, one RK4 step, the envelope check, the log row), run
over a set of drones serially (:func:`advance_kernel`, the only one a Python controller
may run in) or on numba's threads (:func:`advance_parallel_kernel`), and the in-process
exchange loop around them (:func:`fly_kernel`). :class:`swarm.engine.sim.DroneSet` owns the
arrays they step; :func:`swarm.engine.sim.fly` decides which loop runs.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm.control.cascade import cascade_kernel
from swarm.control.layout import N_REF, S_ACC, TARGET
from swarm.formation.references import B_DEVIATION, REF_CONSENSUS, pva_rows_kernel, reference_kernel
from swarm.model.dynamics import N_STATE, rk4_kernel
from swarm.model.envelope import breach_kernel
from swarm.model.wind import paper_signal_kernel, wind_kernel

# Scratch rows one drone's tick needs (its own set per drone in flight, so that drones can
# be stepped in parallel): RK4 stages (5, 12), disturbance accel [m/s^2], the reference
# row, the slot kinematics, the inner loops' target, rotor speeds [rad/s], inputs,
# disturbance estimates. (The held air velocity outlives a call: DroneSet.air.)
_RK4_WORK = 5 * N_STATE  # rk4_kernel's work rows (5, N_STATE)
_SCRATCH = (_RK4_WORK, 3, N_REF, 9, TARGET, 4, 4, 4)


@numba.njit(cache=True)
def _scratch_size():
    k = 0
    for size in _SCRATCH:
        k += size
    return k


@numba.njit(cache=True)
def _scratch_views(s):
    """One drone's scratch rows (:data:`_SCRATCH`), views into ``s (_scratch_size(),)``."""
    work = s[0:_RK4_WORK].reshape((5, N_STATE))
    o = _RK4_WORK
    accel = s[o:o + 3]
    o += 3
    ref = s[o:o + N_REF]
    o += N_REF
    slot = s[o:o + 9]
    tgt = s[o + 9:o + 9 + TARGET]
    o += 9 + TARGET
    return work, accel, ref, slot, tgt, s[o:o + 4], s[o + 4:o + 8], s[o + 8:o + 12]


@numba.njit(cache=True, error_model="numpy")
def advance_kernel(x, c, g, p, plant, payload_t, traj, mode, base, dist, widx, wind_every,
                   air, rotor, wparams, wmodes, wgusts, env, halted, crash_step, crash_why,
                   step0, dt, log_every, log_x, log_ref, log_w, log_wind, log_d, log_u,
                   log_sat, sat_steps):
    """Advance ``M`` drones by ``traj.shape[1]`` ticks from global step ``step0``, one
    drone after the other.

    Shapes: ``x (M, 12)``, ``c (M, N_CSTATE)``, ``g (M, N_GAINS)``, ``p (M, N_PARAMS)``
    the vehicle the controller's model knows, ``plant (M, 2, N_PARAMS)`` the one that
    flies before and after its payload is added at ``payload_t (M,)`` [s],
    ``traj (B, n, N_TRAJ)`` each scenario's trajectory rows, ``mode (M,)`` and
    ``base (M, N_BASE)`` how each drone's reference derives from them, ``dist (M, N_DIST)``,
    ``widx (M,)`` which scenario (wind field, trajectory) a drone belongs to,
    ``wind_every (B,)`` each scenario's ticks per wind sample (0: no wind), ``air (M, 3)``
    each drone's air velocity as last sampled (held until the next sample), ``rotor (M,
    4)`` the rotor speeds of each drone's last tick [rad/s] (written),
    ``wparams/wmodes`` stacked per scenario, ``wgusts`` per drone (a gust may hit only
    some: :func:`swarm.model.wind.gusts.gusts_for`), ``env (B,
    N_ENVELOPE)`` each scenario's flight envelope. Logs row ``step // log_every`` when
    ``step % log_every == 0``: the state at the start of the tick and what was applied
    over it. A drone whose state leaves the envelope gets ``crash_step`` (the step it
    did) and ``crash_why`` (:data:`swarm.model.envelope.BREACHES`) and is stepped no more; nor
    is one ``halted``. Returns how many drones crashed in this call.
    """
    scratch = np.empty(_scratch_size())
    crashed = 0
    for m in range(x.shape[0]):
        if halted[m] or crash_step[m] >= 0:
            continue
        work, accel, ref, slot, tgt, w, u, d = _scratch_views(scratch)
        crashed += _drone_kernel(m, x, c, g, p, plant, payload_t, traj, mode, base, dist,
                                 widx, wind_every, air, rotor, wparams, wmodes, wgusts, env,
                                 crash_step, crash_why, step0, dt, log_every, log_x, log_ref,
                                 log_w, log_wind, log_d, log_u, log_sat, sat_steps, work,
                                 accel, ref, slot, tgt, w, u, d)
    return crashed


@numba.njit(cache=True, error_model="numpy", parallel=True)
def advance_parallel_kernel(x, c, g, p, plant, payload_t, traj, mode, base, dist, widx,
                            wind_every, air, rotor, wparams, wmodes, wgusts, env, halted,
                            crash_step, crash_why, step0, dt, log_every, log_x, log_ref,
                            log_w, log_wind, log_d, log_u, log_sat, sat_steps):
    """:func:`advance_kernel` on numba's threads (``NUMBA_NUM_THREADS``, or fewer after
    :func:`numba.set_num_threads`): the drones are independent over a chunk and each has
    scratch rows of its own, so the numbers are the serial kernel's to the bit. Not for a
    drone set with Python controllers: objmode cannot run in a parallel region.

    On one thread too it beats :func:`advance_kernel` (numba compiles a parallel loop's
    body knowing that its arrays do not overlap); ``bench/engine.py`` shows both.
    """
    scratch = np.empty((x.shape[0], _scratch_size()))
    crashed = 0
    for m in numba.prange(x.shape[0]):
        if halted[m] or crash_step[m] >= 0:
            continue
        work, accel, ref, slot, tgt, w, u, d = _scratch_views(scratch[m])
        crashed += _drone_kernel(m, x, c, g, p, plant, payload_t, traj, mode, base, dist,
                                 widx, wind_every, air, rotor, wparams, wmodes, wgusts, env,
                                 crash_step, crash_why, step0, dt, log_every, log_x, log_ref,
                                 log_w, log_wind, log_d, log_u, log_sat, sat_steps, work,
                                 accel, ref, slot, tgt, w, u, d)
    return crashed


@numba.njit(cache=True, error_model="numpy")
def _drone_kernel(m, x, c, g, p, plant, payload_t, traj, mode, base, dist, widx,
                  wind_every, air, rotor, wparams, wmodes, wgusts, env, crash_step, crash_why,
                  step0, dt, log_every, log_x, log_ref, log_w, log_wind, log_d, log_u,
                  log_sat, sat_steps, work, accel, ref, slot, tgt, w, u, d):
    """Drone ``m``'s ticks of :func:`advance_kernel`, with the scratch rows ``work ..
    d`` (:data:`_SCRATCH`); 1 if it crashed, else 0."""
    n = traj.shape[1]
    xm, cm, gm, pm, b, wind = x[m], c[m], g[m], p[m], widx[m], air[m]
    every = wind_every[b]
    before, after, t_payload = plant[m, 0], plant[m, 1], payload_t[m]
    terms = np.empty(wmodes.shape[2] // 3)  # the wind's mode sum (once a chunk, not a tick)
    for j in range(n):
        step = step0 + j
        t = step * dt
        if every > 0 and step % every == 0:
            # Held over the next `every` ticks, so sampled at their middle (where the
            # drone will be then, at its present velocity): the hold then lags by nothing,
            # and its error is second order in the hold. every = 1: this tick's start.
            h = 0.5 * (every - 1) * dt
            wind[0], wind[1], wind[2] = wind_kernel(
                t + h, xm[0] + h * xm[3], xm[1] + h * xm[4], xm[2] + h * xm[5],
                wparams[b], wmodes[b], wgusts[m], terms)
        accel[0] = accel[1] = accel[2] = 0.0
        if dist[m, 0] != 0.0 and t >= dist[m, 1]:
            tau = t - dist[m, 1] if dist[m, 2] != 0.0 else t
            a = dist[m, 4] * paper_signal_kernel(tau)
            if dist[m, 3] != 0.0:
                a /= (after if t >= t_payload else before)[0]
            accel[int(dist[m, 5])] = a
        reference_kernel(traj[b], mode[m], base[m], j, dt, ref, slot)
        flags = cascade_kernel(xm, ref, cm, gm, pm, dt, w, u, d, tgt)
        rotor[m, 0], rotor[m, 1], rotor[m, 2], rotor[m, 3] = w[0], w[1], w[2], w[3]
        if flags != 0:
            sat_steps[m] += 1
        if step % log_every == 0:
            r = step // log_every
            if r < log_x.shape[0]:
                log_x[r, m] = xm
                log_ref[r, m] = ref[0:3]
                log_w[r, m] = w
                log_wind[r, m] = wind
                log_d[r, m] = d
                log_u[r, m] = u
                log_sat[r, m] = flags
        rk4_kernel(xm, w, after if t >= t_payload else before, wind, accel, dt, work)
        why = breach_kernel(xm, env[b])
        if why != 0:
            crash_step[m], crash_why[m] = step + 1, why
            return 1
    return 0


@numba.njit(cache=True)
def exchanged_kernel(x, c, out):
    """What each drone tells its neighbours, ``out (M, 9)``: its position [m], velocity
    [m/s] and the commanded acceleration of its last sample [m/s^2]."""
    for m in range(x.shape[0]):
        for q in range(6):
            out[m, q] = x[m, q]
        for q in range(3):
            out[m, 6 + q] = c[m, S_ACC + q]


@numba.njit(cache=True, error_model="numpy")
def fly_kernel(x, c, g, p, plant, payload_t, traj, mode, base, dist, widx, wind_every, air,
               rotor, wparams, wmodes, wgusts, env, halted, crash_step, crash_why, step0, dt,
               log_every, log_x, log_ref, log_w, log_wind, log_d, log_u, log_sat,
               sat_steps, chunk, rel, start, lists_start, talker, weight, followers,
               n_followers, held, lead, detour, guard):
    """:func:`fly`'s exchange loop compiled, for ``B`` copies of ``N`` drones (rows
    ``b * N + i``) under the ``pva`` law or decentralised: every ``chunk`` ticks of
    ``traj (B, n, N_TRAJ)`` each copy's references from the states its drones exchange
    (:func:`swarm.formation.references.pva_rows_kernel`, as :meth:`References.rows` computes them),
    then :func:`advance_parallel_kernel` over the chunk. Per copy: ``rel, start (N, 3)``,
    its talker lists padded, ``followers[b, :n_followers[b]]``, ``held (N, 9)``
    (updated), ``lead[b]`` the drone on a detour (-1: none) and ``detour[b, q] (9,)`` its
    deviation over chunk ``q`` (:meth:`References.detour_at` the chunk's first tick).
    Returns ``(ticks done, drones crashed, near)``: it stops after a chunk in which a
    drone crashed, so that the caller can halt its copy, and before a chunk in which a
    drone's command comes within :data:`GUARD_MARGIN` of a safety barrier of its copy
    (:func:`_barrier_near`; ``guard[b]`` its parameters, radius 0: no filter), ``near``
    1, so that the caller's filter (in Python, on OSQP) takes that chunk."""
    n_copies, n = rel.shape[0], rel.shape[1]
    kin = np.empty((n_copies, n, 9))
    modes = mode.reshape((n_copies, n))
    bases = base.reshape((n_copies, n, base.shape[1]))
    done = 0
    while done < traj.shape[1]:
        k = min(chunk, traj.shape[1] - done)
        exchanged_kernel(x, c, kin.reshape((n_copies * n, 9)))
        for b in range(n_copies):
            pva_rows_kernel(kin[b:b + 1], traj[b, done], rel[b], start[b], lists_start[b],
                            talker[b], weight[b], followers[b, :n_followers[b]],
                            held[b:b + 1], modes[b:b + 1], bases[b:b + 1])
            i = lead[b]
            if i >= 0:  # (as References._fly_detour writes it)
                modes[b, i] = REF_CONSENSUS
                for q in range(detour.shape[2]):
                    bases[b, i, B_DEVIATION + q] = detour[b, done // chunk, q]
            if guard[b, 0] > 0.0 and _barrier_near(
                    kin[b], halted[b * n:(b + 1) * n], traj[b, done:done + k], modes[b],
                    bases[b], dt, guard[b]):
                return done, 0, 1  # (the held deviations just computed are recomputed)
        crashed = advance_parallel_kernel(
            x, c, g, p, plant, payload_t, traj[:, done:done + k], mode, base, dist, widx,
            wind_every, air, rotor, wparams, wmodes, wgusts, env, halted, crash_step, crash_why,
            step0 + done, dt, log_every, log_x, log_ref, log_w, log_wind, log_d, log_u,
            log_sat, sat_steps)
        done += k
        if crashed > 0:
            return done, crashed, 0
    return done, 0, 0


GUARD_MARGIN = 1e-6
"""How near a barrier row [m/s^2] a nominal command may come before the compiled loop
hands the chunk to the safety filter: well above the round-off between the two
computations, so that the filter would leave every command it is not shown unchanged."""


@numba.njit(cache=True, error_model="numpy")
def _barrier_near(kin, halted, traj, mode, base, dt, guard):
    """Whether any drone of ``kin (N, 9)`` not ``halted`` has a nominal command (the
    outer loop's law on its row at the chunk's first tick) within :data:`GUARD_MARGIN`
    of a barrier row (:func:`swarm.formation.safety.constraints`) against another drone
    within the radius. ``guard``: radius [m], rate [1/s], separation [m], kp, kd."""
    radius, lam, d, kp, kd = guard[0], guard[1], guard[2], guard[3], guard[4]
    ref, slot = np.empty(N_REF), np.empty(9)
    for i in range(kin.shape[0]):
        if halted[i]:
            continue
        reference_kernel(traj, mode[i], base[i], 0, dt, ref, slot)
        a0 = ref[6] + kp * (ref[0] - kin[i, 0]) + kd * (ref[3] - kin[i, 3])
        a1 = ref[7] + kp * (ref[1] - kin[i, 1]) + kd * (ref[4] - kin[i, 4])
        a2 = ref[8] + kp * (ref[2] - kin[i, 2]) + kd * (ref[5] - kin[i, 5])
        for j in range(kin.shape[0]):
            if j == i or halted[j]:
                continue
            px, py, pz = kin[i, 0] - kin[j, 0], kin[i, 1] - kin[j, 1], kin[i, 2] - kin[j, 2]
            r = math.sqrt(px * px + py * py + pz * pz)
            if r >= radius:
                continue
            if r < 1e-6:  # (coincident: the filter's own rule decides)
                return True
            vx, vy, vz = kin[i, 3] - kin[j, 3], kin[i, 4] - kin[j, 4], kin[i, 5] - kin[j, 5]
            rhs = -0.5 * ((vx * vx + vy * vy + vz * vz) + 2.0 * lam * (px * vx + py * vy + pz * vz)
                          + 0.5 * lam * lam * (r * r - d * d))
            if (px * a0 + py * a1 + pz * a2 - rhs) / r < GUARD_MARGIN:
                return True
    return False
