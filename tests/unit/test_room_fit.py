"""Whether a fleet's references fit the room (groundstation/control/room_fit.py): the 8-blimp grid of docs/results.md
section 9 put its back row on the x_min barrier; the benchmark's layouts now fit; the issue's literal 16-blimp
command (1.5 m apart at the origin) does not."""

from __future__ import annotations

import dataclasses

import pytest

from groundstation.config import SystemConfig
from groundstation.control.room_fit import room_box, room_excursions
from groundstation.fleet import fleet_members

CONFIG = SystemConfig()


def layout(n: int, spacing: float, origin: tuple[float, float, float]):
    config = dataclasses.replace(CONFIG, fleet=dataclasses.replace(CONFIG.fleet, spacing_m=spacing))
    members = fleet_members(config, n, "grid")
    return config, members, [[o + s for o, s in zip(origin, m.slot)] for m in members]


def test_the_box_is_the_room_less_the_blimp_radius_and_the_rollout_margin():
    low, high = room_box(CONFIG)
    inset = CONFIG.room.blimp_radius_m + CONFIG.rta.model_margin_m
    assert list(low) == pytest.approx([v + inset for v in CONFIG.room.min_ned])
    assert list(high) == pytest.approx([v - inset for v in CONFIG.room.max_ned])


def test_the_old_8_blimp_benchmark_starts_its_back_row_on_the_x_min_barrier():
    config, members, starts = layout(8, 1.5, (-1.1, 0.0, -1.0))
    found = room_excursions(config, "line", 4.0, members, starts)
    assert sorted(e.blimp for e in found) == ["01", "02", "03"]  # the back row (the front row ends at x = 2.4 m)
    assert all(e.wall == "x_min" and e.at_start and e.reach_m == pytest.approx(-2.6) for e in found)
    assert found[0].beyond_m == pytest.approx(0.08)
    assert "starts 0.08 m past the room's x_min barrier" in found[0].line()


@pytest.mark.parametrize(("n", "spacing"), [(1, 1.5), (2, 1.5), (4, 1.5), (8, 1.2), (16, 0.9)])
def test_the_benchmarks_layouts_fit(n, spacing):
    config, members, starts = layout(n, spacing, (-1.0, 0.0, -1.0))  # tools/bench_fleet.py
    assert room_excursions(config, "line", 4.0, members, starts) == []


def test_the_issues_16_blimps_at_the_defaults_do_not_fit_and_no_barriers_means_no_warning():
    config, members, starts = layout(16, 1.5, tuple(CONFIG.emulator.start_ned))
    found = room_excursions(config, "line", 4.0, members, starts)
    # rows at x = -2.25, -0.75, 0.75, 2.25 m: the front two end their 2.0 m line past x_max (2.52 m)
    assert sorted(e.blimp for e in found) == [f"{i:02d}" for i in range(9, 17)]
    assert all(e.wall == "x_max" and not e.at_start for e in found)
    assert max(e.reach_m for e in found) == pytest.approx(2.25 + 2.0)
    free = dataclasses.replace(config, room=dataclasses.replace(config.room, barriers=False))
    assert room_excursions(free, "line", 4.0, members, starts) == []


def test_fly_emulator_warns_of_each_blimp_held_at_a_wall(capsys):
    from groundstation.commands.fly_cmd import _warn_room
    from groundstation.flight.station import StationOptions
    from groundstation.records import ControllerKind, TrajectoryKind

    config = dataclasses.replace(CONFIG, emulator=dataclasses.replace(CONFIG.emulator, start_ned=(-1.1, 0.0, -1.0)))
    members = tuple(fleet_members(config, 8, "grid"))
    _warn_room(config, StationOptions(members, ControllerKind.FBL_CBF, TrajectoryKind.LINE, 4.0, 100.0, emulator=True))
    lines = capsys.readouterr().err.splitlines()
    assert [line.split()[4] for line in lines] == ["01", "02", "03"], lines  # the back row, 1.5 m behind the centre
    assert all(line.startswith("groundstation fly: WARNING: blimp ") and "x_min barrier" in line for line in lines)
