"""One Monte Carlo trial of ``swarm tune``: a short single-drone step of one channel, with
random parameter errors and a wind seed.

**The trial** (``duration_s`` at the scenario's ``dt_s``, 5 s at 1 kHz by default) is a
scenario, run by :func:`swarm.engine.sim.simulate_batch` like any other; :func:`trial_scenario`
builds it from the user's scenario (its vehicle, controller and wind are kept; its
drones, trajectory and test signal are replaced):

- **roll / pitch**: the drone hovers at (0, 0, 5) m; its reference is
  :data:`LATERAL_REF_M` away along y (roll) or x (pitch), and the outer loop's tilt
  limit is set to :data:`ANGLE_STEP_DEG`. The outer loop's demand (``kp`` times 100 m,
  500 m/s^2) is a thousand times that limit's, so the angle's target is the limit itself
  from t = 0 until the drone has picked up about 100 m/s: a clean step of
  ``ANGLE_STEP_DEG`` that lasts the whole trial, and that the wind barely tilts (a
  cross demand ``a_x`` turns the clamped vector by ``a_x / a_y`` and shrinks the target
  by its square over 2; with the reference 1 or 10 m away the wind's ``a_x`` moved it
  out of the 2 % band in some trials).
- **yaw**: hover at the reference point, yaw reference :data:`YAW_STEP_RAD` from 0.
- **z**: start :data:`Z_STEP_M` below the hover point.

**Wind**: the scenario's own wind if it has any, else light Dryden turbulence
(:data:`TRIAL_WIND`): ``w20`` 4 m/s with 16 modes a component (not 64: the mode sum is
most of a trial's cost), so that the wind seed matters.

**Parameter errors** (:class:`Errors`, drawn once per trial index from ``--seed`` and
shared by every grid point: common random numbers): the true mass and inertia (all
three axes) are the model's times ``U(0.8, 1.2)``; each drag coefficient K1..K6 is the
model's times a log-uniform factor in ``[0.5, 2]`` (LADRC does not use the drag model,
so this is a plant error); the tuned channel's ``b0`` is its nominal (``1/m`` or
``1/I``) times ``U(0.7, 1.3)``; the wind seed is uniform in ``[0, 2^31)``.

**Metrics** per trial (:func:`trial_metrics`): the 2 % settling time of the channel's
output (the step holds for the whole trial), its overshoot [%], the control effort
(RMS of the channel's input over the trial: torque [N m], or thrust minus the model's
weight [N]) and failure: the drone left the flight envelope, or the output had not
settled by the trial's end.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal, cast, get_args

import numpy as np

from swarm.analysis.metrics import overshoot_pct, settling_time
from swarm.control.ladrc import LadrcGains
from swarm.engine.sim import simulate_batch
from swarm.model.wind import WindConfig
from swarm.scenario import Disturbance, DroneSpec, Scenario, Trajectory

Channel = Literal["roll", "pitch", "yaw", "z"]
CHANNELS: tuple[Channel, ...] = get_args(Channel)
# The LADRC channel (swarm.control.config.LadrcSet field) each tuned channel is.
LADRC_FIELD = {"roll": "phi", "pitch": "theta", "yaw": "psi", "z": "z"}
# Index of the channel in the LADRC order (z, theta, phi, psi): its input u1..u4 in
# Logs.inputs and its drag coefficient's index for the angles (K1..K3).
CHANNEL_INDEX = {"z": 0, "pitch": 1, "roll": 2, "yaw": 3}
STATE_INDEX = {"z": 2, "pitch": 6, "roll": 7, "yaw": 8}  # its output in the 12-state
Drag = tuple[float, float, float, float, float, float]  # K1..K6 [N s/m]

HOVER_M = (0.0, 0.0, 5.0)  # where the trials fly [m]
ANGLE_STEP_DEG = 3.0  # roll and pitch step (the tilt limit the outer loop hits) [deg]
LATERAL_REF_M = 100.0  # roll/pitch: the reference's distance [m]
YAW_STEP_RAD = 0.1  # yaw step [rad]
Z_STEP_M = 0.5  # altitude step [m]
TRIAL_LOG_HZ = 200.0  # 5 ms resolution of the settling time; lighter logs [Hz]
TRIAL_COMM_HZ = 2.0  # one drone exchanges nothing: fewer Python calls a trial [Hz]
TRIAL_WIND = WindConfig(turbulence="dryden", w20_mps=4.0, n_modes=16)

# Ranges of the parameter errors (see the module docstring).
MASS_SCALE = (0.8, 1.2)  # uniform [-]
INERTIA_SCALE = (0.8, 1.2)  # uniform [-]
DRAG_FACTOR = (0.5, 2.0)  # log-uniform, each of K1..K6 [-]
B0_FACTOR = (0.7, 1.3)  # uniform, the tuned channel's b0 [-]
N_DRAW = 10  # columns of Errors.array


@dataclass(frozen=True)
class Errors:
    """The random draws of ``K`` trials (one row per trial index), shared by every grid
    point."""

    mass_scale: np.ndarray  # (K,) true mass / model's [-]
    inertia_scale: np.ndarray  # (K,) true inertia / model's [-]
    drag_factor: np.ndarray  # (K, 6) true K1..K6 / model's [-]
    b0_factor: np.ndarray  # (K,) the tuned channel's b0 / nominal [-]
    wind_seed: np.ndarray  # (K,) int64, the wind field's seed

    @classmethod
    def draw(cls, k: int, seq: np.random.SeedSequence) -> Errors:
        """``k`` trials' draws from ``seq`` (a fixed order: the same seed, the same
        draws)."""
        rng = np.random.default_rng(seq)
        lo, hi = np.log(DRAG_FACTOR[0]), np.log(DRAG_FACTOR[1])
        return cls(mass_scale=rng.uniform(*MASS_SCALE, k),
                   inertia_scale=rng.uniform(*INERTIA_SCALE, k),
                   drag_factor=np.exp(rng.uniform(lo, hi, (k, 6))),
                   b0_factor=rng.uniform(*B0_FACTOR, k),
                   wind_seed=rng.integers(0, 2**31, k))

    @property
    def array(self) -> np.ndarray:
        """``(K, N_DRAW)``: mass, inertia, K1..K6, b0 factor, wind seed (as a float:
        exact below 2^53)."""
        return np.column_stack((self.mass_scale, self.inertia_scale, self.drag_factor,
                                self.b0_factor, self.wind_seed.astype(np.float64)))

    def __len__(self) -> int:
        return len(self.mass_scale)

    def as_dict(self) -> dict:
        return {"mass_scale": self.mass_scale, "inertia_scale": self.inertia_scale,
                "drag_factor": self.drag_factor, "b0_factor": self.b0_factor,
                "wind_seed": self.wind_seed}


DISTRIBUTIONS = {
    "mass_scale": f"uniform{MASS_SCALE}",
    "inertia_scale": f"uniform{INERTIA_SCALE} (all three axes)",
    "drag_factor": f"log-uniform{DRAG_FACTOR}, each of K1..K6",
    "b0_factor": f"uniform{B0_FACTOR}, the tuned channel's b0 over its nominal",
    "wind_seed": "uniform integer in [0, 2^31)",
}


def trial_scenario(base: Scenario, channel: Channel, duration_s: float = 5.0) -> Scenario:
    """The nominal trial of ``channel`` built from ``base`` (see the module docstring)."""
    x0, ref, yaw = list(HOVER_M), list(HOVER_M), 0.0
    ctrl = base.controller
    if channel in ("roll", "pitch"):
        ref[1 if channel == "roll" else 0] += LATERAL_REF_M
        ctrl = replace(ctrl, position=replace(ctrl.position, tilt_max_deg=ANGLE_STEP_DEG))
    elif channel == "yaw":
        yaw = YAW_STEP_RAD
    else:
        x0[2] -= Z_STEP_M
    return replace(
        base, name=f"{base.name}-tune-{channel}", duration_s=duration_s,
        description=f"swarm tune trial: {channel} step", log_hz=TRIAL_LOG_HZ,
        comm_hz=TRIAL_COMM_HZ, controller=ctrl,
        drones=(DroneSpec(id=0, initial_position_m=(x0[0], x0[1], x0[2])),),
        trajectory=Trajectory(kind="hover", position_m=(ref[0], ref[1], ref[2]), yaw_rad=yaw),
        disturbance=Disturbance(enabled=False),
        wind=base.wind if base.wind.blows else TRIAL_WIND)


def step_of(channel: Channel) -> tuple[float, float, float | None]:
    """``(start, target, window end [s] or None: the whole trial)`` of the channel's
    output in its trial (every channel's step holds to the trial's end: None). The roll
    target is negative: a reference at +y asks for a roll to the left (``a_l = -a_y``)."""
    if channel == "roll":
        return 0.0, -math.radians(ANGLE_STEP_DEG), None
    if channel == "pitch":
        return 0.0, math.radians(ANGLE_STEP_DEG), None
    if channel == "yaw":
        return 0.0, YAW_STEP_RAD, None
    return HOVER_M[2] - Z_STEP_M, HOVER_M[2], None


def nominal_b0(s: Scenario, channel: Channel) -> float:
    """The channel's nominal ``b0`` (as :meth:`ControllerConfig.packed` resolves it)."""
    v = s.vehicle
    return (1.0 / v.mass_kg, 1.0 / v.inertia_kg_m2[0], 1.0 / v.inertia_kg_m2[1],
            1.0 / v.inertia_kg_m2[2])[CHANNEL_INDEX[channel]]


def with_trial(trial: Scenario, channel: Channel, wo: float, wc: float,
               draw: np.ndarray) -> Scenario:
    """The trial flown with bandwidths ``wo, wc`` [rad/s] and one row of
    :attr:`Errors.array`."""
    name = LADRC_FIELD[channel]
    b0 = nominal_b0(trial, channel) * float(draw[8])
    with warnings.catch_warnings():  # (wc >= wo warns; the grid may hold such points)
        warnings.simplefilter("ignore")
        gains = LadrcGains(omega_c=wc, omega_o=wo, b0=b0)
    channel_gains: dict[str, Any] = {name: gains}
    ladrc = replace(trial.controller.ladrc, **channel_gains)
    v = trial.vehicle
    drag = cast(Drag, tuple(float(k * f) for k, f in zip(v.drag, draw[2:8], strict=True)))
    return replace(trial, seed=int(draw[9]),
                   controller=replace(trial.controller, ladrc=ladrc),
                   vehicle=replace(v, drag=drag),  # (LADRC does not read the drag model)
                   plant=replace(trial.plant, mass_scale=float(draw[0]),
                                 inertia_scale=float(draw[1])))


N_METRICS = 4  # columns of trial_metrics: settling [s], overshoot [%], effort, failed (0/1)


def trial_metrics(trial: Scenario, channel: Channel, t: np.ndarray, state: np.ndarray,
                  inputs: np.ndarray, crashed: bool) -> np.ndarray:
    """``(N_METRICS,)`` of one trial from its logs ``t (T,)``, ``state (T, 12)``,
    ``inputs (T, 4)``: settling time [s] (NaN: not settled), overshoot [%], effort and
    failed (1.0 if it crashed or did not settle)."""
    start, target, end = step_of(channel)
    keep = t < (end if end is not None else np.inf)
    y = state[keep, STATE_INDEX[channel]]
    u = inputs[keep, CHANNEL_INDEX[channel]]
    if channel == "z":
        u = u - trial.vehicle.mass_kg * trial.vehicle.gravity_mps2
    if crashed or not np.all(np.isfinite(y)):
        return np.array([np.nan, np.nan, np.nan, 1.0])
    ts = settling_time(t[keep], y, target, start=start)
    effort = float(np.sqrt(np.mean(np.square(u))))
    return np.array([ts, overshoot_pct(y, target, start), effort, float(np.isnan(ts))])


@dataclass(frozen=True)
class Job:
    """One batch of trials: what a worker process (or a Dask worker) runs whole."""

    trial: Scenario  # the nominal trial
    channel: Channel
    gains: np.ndarray  # (n, 2) wo, wc [rad/s] per trial
    draws: np.ndarray  # (n, N_DRAW) rows of Errors.array


def run_job(job: Job) -> np.ndarray:
    """``(n, N_METRICS)``: the job's trials as one :func:`simulate_batch`."""
    scenarios = [with_trial(job.trial, job.channel, float(g[0]), float(g[1]), d)
                 for g, d in zip(job.gains, job.draws, strict=True)]
    return metrics_of(scenarios, job.channel)


def metrics_of(scenarios: Sequence[Scenario], channel: Channel) -> np.ndarray:
    """``(n, N_METRICS)`` of trial scenarios run as one batch."""
    out = np.empty((len(scenarios), N_METRICS))
    for k, r in enumerate(simulate_batch(scenarios, kind="ladrc")):
        out[k] = trial_metrics(r.scenario, channel, r.logs.t, r.logs.state[:, 0],
                               r.logs.inputs[:, 0], bool(r.crashes))
    return out
