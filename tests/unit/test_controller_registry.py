"""The controller seam: one builder per ControllerKind, a base with no-op optional methods, a typed reference phase."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.config import SystemConfig
from groundstation.control import CONTROLLERS, Controller, ControlOutput, make_controller
from groundstation.records import ControllerKind, ReferencePhase
from groundstation.trajectory import Reference, make_trajectory

CONFIG = SystemConfig()


def test_every_controller_kind_has_a_builder():
    assert set(CONTROLLERS) == set(ControllerKind)


@pytest.mark.parametrize("kind", [ControllerKind.FBL_CBF, ControllerKind.FBL, ControllerKind.LQR])
def test_each_builder_makes_a_controller_of_its_kind(kind):
    controller = make_controller(kind, CONFIG, 100.0)
    assert isinstance(controller, Controller)
    assert controller.name == kind.value


def test_a_plain_string_finds_its_kind_and_an_unknown_one_is_refused_by_name():
    assert make_controller("fbl", CONFIG, 100.0).name == "fbl"  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"unknown controller 'pid': expected fbl-cbf, fbl, lqr, nmpc, nmpc-rti"):
        make_controller("pid", CONFIG, 100.0)  # type: ignore[arg-type]


def test_the_optional_methods_are_no_ops_on_a_controller_that_has_none():
    class Minimal(Controller):
        name = "minimal"

        def step(self, t, x, reference):
            return ControlOutput(u=np.ones(4), u_nominal=np.ones(4))

    ref = Reference(np.zeros(4), np.zeros(4), np.zeros(4))
    minimal = Minimal()
    assert minimal.prepare(0.0, np.zeros(12), ref) is None
    assert minimal.set_neighbours([("02", np.zeros(12))]) is None
    np.testing.assert_array_equal(minimal.step(0.0, np.zeros(12), ref).u, np.ones(4))


def test_a_controller_without_step_cannot_be_built():
    class NoStep(Controller):
        name = "nostep"

    with pytest.raises(TypeError, match="step"):
        NoStep()  # type: ignore[abstract]


def test_the_reference_phase_is_typed_through_the_trajectory():
    line = make_trajectory("line", CONFIG.trajectories, np.zeros(3))  # type: ignore[arg-type]
    phases = [line(t).phase for t in (0.0, line.move_duration + 0.5, line.duration + 0.5)]
    assert phases == [ReferencePhase.TRACK, ReferencePhase.SETTLE, ReferencePhase.DONE]
    assert all(isinstance(p, ReferencePhase) for p in phases)
