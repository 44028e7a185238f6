"""Controllers behind one interface (`Controller`, groundstation.control.base): `controller.step(t, x, reference)
-> ControlOutput`, with no-op `prepare` and `set_neighbours` unless a controller has them.

`make_controller(kind, config, rate_hz)` builds the named one from the system configuration through the registry
keyed by `ControllerKind` (groundstation.control.registry): "fbl-cbf" (the paper's FBL + HOCBF), "fbl" (FBL
alone), "lqr", "nmpc" (the paper's NMPC, IPOPT) or "nmpc-rti" (its real-time iteration). CasADi is imported only
when an NMPC is built. For a fleet, pass `fleet_size` and call `controller.set_neighbours(...)` before each step
(only fbl-cbf acts on them: the separation barrier).
"""

from __future__ import annotations

from groundstation.control.base import CbfReport, Controller, ControllerError, ControlOutput, SolverReport
from groundstation.control.fbl import FeedbackLinearization
from groundstation.control.fbl_cbf import FblCbfController
from groundstation.control.hocbf import Envelope, HocbfFilter
from groundstation.control.lqr import LqrController
from groundstation.control.registry import (
    CONTROLLERS,
    RATE_FREE,
    actuator_envelope,
    make_controller,
    separation_capacity,
)
from groundstation.control.separation import Neighbour, SeparationBarrier, neighbour_from_state

__all__ = [
    "CONTROLLERS",
    "RATE_FREE",
    "CbfReport",
    "ControlOutput",
    "Controller",
    "ControllerError",
    "Envelope",
    "FblCbfController",
    "FeedbackLinearization",
    "HocbfFilter",
    "LqrController",
    "Neighbour",
    "SeparationBarrier",
    "SolverReport",
    "actuator_envelope",
    "make_controller",
    "neighbour_from_state",
    "separation_capacity",
]
