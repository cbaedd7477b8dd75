"""The paper's baseline: "PD with compensation".

Read as PD on the inner channels (pitch, roll, yaw, altitude) in normalised
(acceleration) form, with the known model terms cancelled: gravity, the inertia
coupling, the gyroscopic term and the drag of the paper's equations. No observer, so a
disturbance the model does not know is fought by the proportional term alone. The
cancellation itself lives in :mod:`swarm.control.cascade`, which knows the model.

Where the derivative acts matters: on the error (``kd de/dt``, differentiated
numerically) every step of the attitude reference from the outer loop gives a
derivative kick; on the measurement (``-kd dy/dt``, plus the reference's own known
derivative) it does not, but then the attitude loop is ``s^2 + 15 s + 15``, whose slow
pole at -1.1 rad/s is slower than the outer position loop (poles -1.4, -3.6), and the
cascade diverges. On the error, the zero at ``-kp/kd = -1`` nearly cancels that pole and
the loop acts like a first-order one of bandwidth ~14 rad/s. So the default is the
error form; ``swarm paper`` reports the measurement form too.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from typing import Literal

from swarm.ranges import check_ranges, spec

DerivativeMode = Literal["measurement", "error"]
DERIVATIVE_MODES: tuple[DerivativeMode, ...] = typing.get_args(DerivativeMode)


@dataclass(frozen=True)
class PdGains:
    """Gains of the compensated PD inner loops (the paper: kp = kd = 15, all channels)."""

    kp: float = spec(15.0, lo=1e-3, hi=1e4, unit="1/s^2",  # [1/s^2]
                     doc="proportional gain")
    kd: float = spec(15.0, lo=1e-3, hi=1e4, unit="1/s",  # [1/s]
                     doc="derivative gain")
    derivative: DerivativeMode = spec("error",
                           doc="where the derivative acts: on the error or the measurement")

    def __post_init__(self) -> None:
        check_ranges(self)  # (the choice of derivative too)
