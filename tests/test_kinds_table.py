"""The built-in controller kinds are one table (``swarm.control.config.BUILTIN_KINDS``):
the registry's order, ``ControllerConfig``'s fields, its packing and the cascade's
branches all agree with it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm.control import kinds
from swarm.control.cascade import cascade_kernel
from swarm.control.config import BUILTIN_KINDS, LESO_KINDS, ControllerConfig
from swarm.control.layout import G_KIND, G_POS_OBS, G_SLOT, R_Z, TARGET, X_Z
from swarm.control.mpc import Mpc
from swarm.model.dynamics import Vehicle

DT = 0.001
VEHICLE = Vehicle()


def test_the_table_is_the_registry_in_code_order():
    assert tuple(k.name for k in BUILTIN_KINDS) == kinds.BUILTIN
    assert [k.code for k in BUILTIN_KINDS] == [kinds.code(k.name) for k in BUILTIN_KINDS]
    assert [k.code for k in BUILTIN_KINDS] == list(range(len(BUILTIN_KINDS)))
    assert kinds.K_PYTHON not in [k.code for k in BUILTIN_KINDS]
    assert LESO_KINDS == tuple(k.name for k in BUILTIN_KINDS if k.observer)


def test_controller_config_holds_one_table_per_kind_and_nothing_else():
    cfg = ControllerConfig()
    for k in BUILTIN_KINDS:
        assert isinstance(getattr(cfg, k.name), k.params), k.name
    names = {f.name for f in dataclasses.fields(ControllerConfig)}
    assert names == {"kind", "position", "custom", *(k.name for k in BUILTIN_KINDS)}


class _Owner:
    pass


@pytest.mark.parametrize("row", BUILTIN_KINDS, ids=lambda k: k.name)
def test_every_branch_of_the_cascade_covers_the_kind(row):
    """One sample of the kernel, a drone at rest 1 m below its reference, the position
    observer on. A kind the kernel's inner-loop branch does not name falls to the
    registered-controller branch, which reads a slot no drone claimed (a KeyError); its
    LESOs' estimates are finite exactly when the table says it has LESOs; and the
    second branch (after the allocation) predicts them: the altitude observer's rate
    estimate moves toward the climb the drone was commanded."""
    cfg = dataclasses.replace(ControllerConfig(kind=row.name),
                              position=dataclasses.replace(ControllerConfig().position,
                                                           observer_omega_o=5.0))
    g = cfg.packed(VEHICLE, DT)
    assert g[G_KIND] == row.code
    x = np.zeros(12)
    x[X_Z] = 5.0
    c = cfg.initial_state(x[None], g[None])[0]
    owner = _Owner()  # (a drone set's stand-in: the slot lives as long as it does)
    if row.name == "mpc":  # its outer loop is a QP in Python, in a claimed slot
        mpc = Mpc(cfg.mpc, cfg.position.tilt_max_deg, VEHICLE)
        g[G_SLOT] = kinds.claim_slots(owner, [mpc])[0]
    else:
        g[G_SLOT] = 10**9  # (no drone has it: the Python branch would raise)
    ref = np.zeros(10)
    ref[R_Z] = 6.0
    w, u, d, tgt = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(TARGET)
    z2_before = c[1]
    cascade_kernel(x, ref, c, g, VEHICLE.packed, DT, w, u, d, tgt)
    assert np.all(np.isfinite(w)) and np.all(w > 0)
    assert np.all(np.isfinite(d)) == row.observer
    assert np.all(np.isnan(d)) == (not row.observer)
    assert (g[G_POS_OBS] == 1.0) == row.observer  # (packed() asks the table)
    if row.observer:
        assert c[1] > z2_before  # the altitude LESO was predicted after the allocation
    else:
        assert c[1] == z2_before  # (a kind without LESOs leaves their slots alone)
