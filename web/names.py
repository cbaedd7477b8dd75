"""Controller names as the panel, legends and layer titles show them.

A run's controller is named by ``swarm.engine.sim.controller_name(kind, coupling, n_drones)``:
``<coupling>_<kind>`` for a formation (``consensus_ladrc``, ``decentralised_pd``, the
names of ``swarm.analysis.compare.CONTROLLERS``), the bare kind for one drone. A replay reads it
from the run's ``manifest.json``; a live view is told the kind and coupling of the
launch (:func:`web.app.scenario_settings`).
"""

from __future__ import annotations

from swarm.analysis.compare import CONTROLLERS
from swarm.formation.consensus import COUPLINGS

__all__ = ["long_label", "short_label", "split_controller"]

# one per swarm.formation.consensus.COUPLINGS
_SHORT = {"consensus": "cons", "decentralised": "dec"}


def split_controller(controller: str) -> tuple[str, str | None]:
    """``(kind, coupling)`` of a controller name; coupling None for a bare kind (one
    drone) or a name of another form."""
    if controller in CONTROLLERS:
        return CONTROLLERS[controller]
    for coupling in COUPLINGS:
        if controller.startswith(f"{coupling}_"):
            return controller[len(coupling) + 1:], coupling
    return controller, None


def short_label(controller: str) -> str:
    """``consensus_ladrc`` -> ``cons LADRC``, ``decentralised_pd`` -> ``dec PD``; any other
    name as it is."""
    kind, coupling = split_controller(controller)
    return controller if coupling is None else f"{_SHORT.get(coupling, coupling)} {kind.upper()}"


def long_label(controller: str) -> str:
    """``consensus_ladrc`` -> ``consensus LADRC``, ...; any other name as it is."""
    kind, coupling = split_controller(controller)
    return controller if coupling is None else f"{coupling} {kind.upper()}"
