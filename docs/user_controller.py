"""A user's inner loops in plain Python: PD on attitude and altitude, with gravity and
the tilt compensated. Select it with `kind = "plain_pd"` under [controller]; its gains
are the [controller.plain_pd] table."""

import math
from dataclasses import dataclass

from swarm.control.kinds import register


@dataclass(frozen=True)
class PlainPdParams:
    omega_attitude: float = 12.0  # closed-loop bandwidth of pitch, roll and yaw [rad/s]
    omega_altitude: float = 3.0  # of altitude [rad/s]


class PlainPd:
    def __init__(self, params: PlainPdParams, vehicle, dt: float) -> None:
        self.w, self.wz = params.omega_attitude, params.omega_altitude
        self.m, self.g, self.inertia = vehicle.mass_kg, vehicle.gravity_mps2, vehicle.inertia_kg_m2

    def step(self, x, target):
        """x: the state (12,); target: [z, z', z'' (m, m/s, m/s^2), pitch, roll, yaw (rad)]."""
        z, dz, ddz, *angles = target
        w, wz = self.w, self.wz
        az = wz * wz * (z - x[2]) + 2 * wz * (dz - x[5]) + ddz
        u1 = self.m * (az + self.g) / max(math.cos(x[6]) * math.cos(x[7]), 0.5)  # [N]
        torques = [self.inertia[k] * (w * w * (angles[k] - x[6 + k]) - 2 * w * x[9 + k])
                   for k in range(3)]  # [N m]
        return [u1, *torques]


register("plain_pd", PlainPd, PlainPdParams, doc="PD inner loops in plain Python")
