"""Whether a fleet's references fit the room (groundstation/control/room_fit.py): the 8-blimp grid of docs/results.md
section 9 put its back row on the x_min barrier and left its front row no room to brake; layouts that fit; the
issue's literal 16-blimp command (1.5 m apart at the origin) does not."""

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
    assert sorted(e.blimp for e in found) == ["01", "02", "03", "07", "08"]
    back = [e for e in found if e.blimp in ("01", "02", "03")]
    assert all(e.wall == "x_min" and e.at_start and not e.braking and e.reach_m == pytest.approx(-2.6) for e in back)
    assert back[0].beyond_m == pytest.approx(0.08)
    assert "starts 0.08 m past the room's x_min barrier" in back[0].line()
    # the front row's line ends at x = 2.4 m, inside the box, but at 0.2 m/s the rollout meets x_max ~0.6 m before
    front = [e for e in found if e.blimp in ("07", "08")]
    assert all(e.wall == "x_max" and e.braking and 1.7 < e.reach_m < 2.1 for e in front), front
    assert "too fast to brake before the room's x_max barrier" in front[0].line()


@pytest.mark.parametrize(("n", "spacing", "x0"), [(1, 1.5, -1.0), (2, 1.5, -1.0), (4, 1.5, -1.0), (8, 1.1, -1.32)])
def test_layouts_that_fit_the_barriers_and_the_braking_room(n, spacing, x0):
    config, members, starts = layout(n, spacing, (x0, 0.0, -1.0))
    assert room_excursions(config, "line", 4.0, members, starts) == []


@pytest.mark.parametrize(("n", "spacing", "front"), [(8, 1.2, ["07", "08"]), (16, 0.9, ["13", "14", "15", "16"])])
def test_the_benchmarks_big_layouts_leave_the_front_row_no_room_to_brake(n, spacing, front):
    """tools/bench_fleet.py's 8 and 16 (results.md section 9): inside the barriers, but the front row is handed to the
    backup before its line ends (measured: blimp 07 of 8 on the backup 61 % of its flight)."""
    config, members, starts = layout(n, spacing, (-1.0, 0.0, -1.0))
    found = room_excursions(config, "line", 4.0, members, starts)
    assert sorted(e.blimp for e in found) == front
    assert all(e.braking and e.wall == "x_max" for e in found)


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
    assert [line.split()[4] for line in lines] == ["01", "02", "03", "07", "08"], lines  # back and front rows
    assert all(line.startswith("groundstation fly: WARNING: blimp ") for line in lines)
    assert all("x_min barrier" in line for line in lines[:3]) and all("x_max barrier" in line for line in lines[3:])
