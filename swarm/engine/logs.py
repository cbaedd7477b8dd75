"""The logged time series of a run: one schema, read by the engine that writes them, the
launcher that assembles a distributed run's, the run directory that stores them
(``trajectory.npz``) and the web view that replays them.

Each logged array is a field of :class:`Logs` whose metadata gives its per-drone width,
dtype and the value of a row that was never logged. Rows are samples at ``log_hz``; the
middle axis is the drone (in the scenario's order, or the owned rows of a drone set).
"""

from __future__ import annotations

from dataclasses import Field, dataclass, field, fields
from pathlib import Path

import numpy as np

from swarm.model.dynamics import N_STATE


def _logged(width: int | None, dtype: type = np.float64, fill: float = np.nan) -> dict:
    """A logged array's metadata: ``(T, M, width)``, or ``(T, M)`` if ``width`` is None."""
    return {"width": width, "dtype": dtype, "fill": fill}


@dataclass
class Logs:
    """Logged time series of a set of drones, ``T`` rows at ``log_hz``."""

    t: np.ndarray  # (T,) sample times [s]
    # (T, M, N_STATE) x, y, z [m], vx, vy, vz [m/s] (world), theta, phi, psi [rad], p, q, r
    # [rad/s]
    state: np.ndarray = field(metadata=_logged(N_STATE))
    reference: np.ndarray = field(metadata=_logged(3))  # (T, M, 3) the position reference [m]
    rotor_speed: np.ndarray = field(metadata=_logged(4))  # (T, M, 4) [rad/s]
    wind: np.ndarray = field(metadata=_logged(3))  # (T, M, 3) air velocity at the drone [m/s]
    # (T, M, 4) the LESOs' total-disturbance estimates z3 per channel (z, theta, phi, psi)
    disturbance_estimate: np.ndarray = field(metadata=_logged(4))
    inputs: np.ndarray = field(metadata=_logged(4))  # (T, M, 4) applied u1 [N], u2, u3, u4 [N m]
    # (T, M) the allocation's limit bits (swarm.model.dynamics)
    saturation: np.ndarray = field(metadata=_logged(None, np.int64, 0))

    @classmethod
    def empty(cls, rows: int, m: int, dt_log: float) -> Logs:
        """``rows`` unlogged samples of ``m`` drones."""
        return cls(t=np.arange(rows) * dt_log, **{
            f.name: np.full(_shape(f, rows, m), f.metadata["fill"], f.metadata["dtype"])
            for f in LOGGED})

    @classmethod
    def on_disk(cls, folder: Path, rows: int, m: int, dt_log: float) -> Logs:
        """Logs backed by ``<name>.npy`` files in ``folder``, written in place by the kernel.

        The pages belong to the files, so what was logged survives even a SIGKILL of the
        process that wrote it.
        """
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {}
        for f in LOGGED:
            # Filled under a temporary name, then renamed: a reader never sees the zeros
            # of a new file as logged rows. The mapping survives the rename.
            tmp = folder / f".{f.name}.npy.tmp"
            mm = np.lib.format.open_memmap(tmp, mode="w+", dtype=f.metadata["dtype"],
                                           shape=_shape(f, rows, m))
            mm[:] = f.metadata["fill"]
            tmp.replace(folder / f"{f.name}.npy")
            arrays[f.name] = mm
        return cls(t=np.arange(rows) * dt_log, **arrays)

    @classmethod
    def load(cls, folder: Path, dt_log: float) -> Logs:
        """Logs that :meth:`on_disk` wrote (possibly by a process that died)."""
        arrays = {f.name: np.load(folder / f"{f.name}.npy") for f in LOGGED}
        return cls(t=np.arange(arrays["state"].shape[0]) * dt_log, **arrays)

    def arrays(self) -> dict[str, np.ndarray]:
        """The logged arrays by name (not ``t``)."""
        return {f.name: getattr(self, f.name) for f in LOGGED}

    def drones(self, which: slice) -> Logs:
        """The logs of drones ``which`` (views, not copies)."""
        return Logs(self.t, **{k: v[:, which] for k, v in self.arrays().items()})

    def put(self, i: int, part: Logs, j: int = 0) -> None:
        """Copy drone ``j`` of ``part`` into drone ``i`` of these logs."""
        for name, v in self.arrays().items():
            v[:, i] = getattr(part, name)[:, j]


def _shape(f: Field, rows: int, m: int) -> tuple[int, ...]:
    width = f.metadata["width"]
    return (rows, m) if width is None else (rows, m, width)


LOGGED = tuple(f for f in fields(Logs) if f.metadata)
NAMES = tuple(f.name for f in LOGGED)  # the logged arrays, in the kernel's order
FILES = tuple(f"{name}.npy" for name in NAMES)  # a drone process's log files
WIDTHS = {f.name: f.metadata["width"] for f in LOGGED}  # per drone (None: one number)
