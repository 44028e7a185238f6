"""The controller seam: one builder per ControllerKind, a base with no-op optional methods, a typed reference phase."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.config import SystemConfig
from groundstation.control import CONTROLLERS, RATE_FREE, Controller, ControlOutput, make_controller
from groundstation.model import hover_state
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


@pytest.mark.parametrize("kind", sorted(RATE_FREE))
def test_a_rate_free_controller_steps_the_same_built_for_any_rate(kind):
    """A flight keeps a RATE_FREE controller when it learns the camera's rate: built for 50 or 120 Hz it must command
    the same, tick by tick, along a line (for fbl-cbf with the barrier binding on every tick). LQR, discretised for its
    rate, does not: the check can tell."""
    line = make_trajectory("line", CONFIG.trajectories, np.zeros(3))  # type: ignore[arg-type]

    def commands(k: ControllerKind, rate_hz: float) -> np.ndarray:
        controller, x, out = make_controller(k, CONFIG, rate_hz), hover_state(np.zeros(3)), []
        for i in range(200):
            t = 0.05 * i
            x = x.copy()
            x[6:9] = line(t).y[:3] + np.array([0.05, -0.03, 0.02]) * np.sin(t)  # off the line, and moving
            x[9:11] = 0.07 * np.cos(t), -0.06 * np.sin(2 * t)  # rolled and pitched about the barrier's 5 degrees
            out.append(controller.step(t, x, line(t)).u)
        return np.array(out)

    np.testing.assert_allclose(commands(kind, 50.0), commands(kind, 120.0), rtol=0, atol=1e-12)
    assert np.abs(commands(ControllerKind.LQR, 50.0) - commands(ControllerKind.LQR, 120.0)).max() > 1e-6
