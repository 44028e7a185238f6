"""tools/benchlib.py: the one copy of what the bench scripts share, and the scripts use it (no sys.path inserts)."""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import random
import time
from pathlib import Path

import pytest

from tools import benchlib
from tools.benchlib import StealSampler, cpu_model, cpu_seconds, cpu_split, machine, machine_cpu_seconds, quantiles

TOOLS = Path(__file__).resolve().parents[2] / "tools"
SHARED = {"machine", "cpu_seconds", "cpu_split", "quantiles", "percentiles", "steal_seconds", "steal_ticks",
          "cpu_jiffies", "StealSampler", "over_links", "link_kinds", "write_results", "print_side_by_side"}


def test_quantiles_are_nearest_rank_values_of_the_sample():
    rng = random.Random(7)
    for n in (1, 2, 3, 10, 99, 100, 101, 1000):
        values = [rng.uniform(-5, 5) for _ in range(n)]
        q = quantiles(values)
        ordered = sorted(values)
        assert q["n"] == n and q["max"] == ordered[-1]
        for p in (50, 90, 99, 99.9):
            value = q[f"p{p:g}"]
            assert value in values  # a measured value, never an interpolation
            below = sum(v <= value for v in values)
            assert below >= p / 100 * n  # at least p % at or below it ...
            assert sum(v < value for v in values) < p / 100 * n  # ... and it is the smallest such value


def test_quantiles_scale_name_and_drop_what_is_not_finite():
    q = quantiles([0.001, 0.002, math.nan, 0.003, math.inf], scale=1e3, suffix="_ms", levels=(50,))
    assert q == {"n": 3, "p50_ms": 2.0, "max_ms": 3.0}
    assert quantiles([]) == {"n": 0} and quantiles([math.nan]) == {"n": 0}


def test_cpu_seconds_of_this_process_grow_with_work():
    before = cpu_seconds(os.getpid())
    end = time.process_time() + 0.05
    while time.process_time() < end:
        pass
    user, system = cpu_split(os.getpid())
    assert user + system >= before + 0.03  # /proc counts in clock ticks (10 ms): 50 ms of work shows as >= 30 ms


def test_machine_names_the_cpu_and_the_cpu_times_are_read(tmp_path):
    assert f"{os.cpu_count()} CPUs ({cpu_model()})" in machine()
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Some CPU 9000\n")
    assert cpu_model(info) == "Some CPU 9000" and cpu_model(tmp_path / "missing") == "unknown CPU"
    times = machine_cpu_seconds()
    assert times["idle"] > 0 and times["steal"] >= 0


def test_steal_around_a_time_is_the_growth_across_the_window():
    sampler = StealSampler()
    sampler.samples = [(0.0, 1.0), (1.0, 1.5), (2.0, 1.75), (3.0, 2.0)]
    assert sampler.steal_around(1.5, 0.5) == 0.25  # the sample at 1.0 to the one at 2.0
    assert sampler.steal_around(0.2, 0.5) == 0.0  # nothing before the window: no claim


def test_the_bench_scripts_import_what_they_share_and_insert_nothing_on_sys_path():
    for path in sorted(TOOLS.glob("*.py")):
        if path.name in ("benchlib.py", "__init__.py"):
            continue
        tree = ast.parse(path.read_text(), str(path))
        defined = {node.name for node in tree.body if isinstance(node, (ast.FunctionDef, ast.ClassDef))}
        assert not defined & SHARED, f"{path.name} defines its own {sorted(defined & SHARED)}: use tools.benchlib"
        assert "sys.path" not in path.read_text(), f"{path.name}: run it as python -m tools.{path.stem}"


def _link_args(*argv: str) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    benchlib.add_link_options(ap)
    return ap.parse_args(list(argv))


def test_rounds_of_links_interleave_the_kinds_in_the_order_given(capsys):
    runs = benchlib.over_links(_link_args("--links", "tcp, tls", "--rounds", "2"), lambda r, kind: (r, kind))
    assert runs == [(0, "tcp"), (0, "tls"), (1, "tcp"), (1, "tls")]
    assert capsys.readouterr().out.splitlines()[0] == "--- round 1/2, link tcp"
    with pytest.raises(SystemExit, match="tls, tcp or both"):
        benchlib.over_links(_link_args("--links", "udp"), lambda r, kind: kind)


def test_results_are_written_alone_or_as_a_list(tmp_path):
    benchlib.write_results(str(tmp_path / "one.json"), [{"a": 1}])
    benchlib.write_results(str(tmp_path / "two.json"), [{"a": 1}, {"a": 2}])
    benchlib.write_results(None, [{"a": 3}])  # no file asked for: nothing written
    assert json.loads((tmp_path / "one.json").read_text()) == {"a": 1}
    assert json.loads((tmp_path / "two.json").read_text()) == [{"a": 1}, {"a": 2}]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.json", "two.json"]


def test_the_side_by_side_table_numbers_the_rounds_and_is_left_out_for_one_run(capsys):
    runs = [{"link": kind, "p50": 10.0 * i} for i, kind in enumerate(["tls", "tcp", "tls", "tcp"])]
    benchlib.print_side_by_side(runs, 2, "ms", f"{'p50':>6}", lambda r: f"{r['p50']:6.1f}")
    lines = capsys.readouterr().out.splitlines()
    assert lines[1:] == ["side by side (ms)", "link  round    p50", "tls       1    0.0", "tcp       1   10.0",
                         "tls       2   20.0", "tcp       2   30.0"]
    benchlib.print_side_by_side(runs[:1], 1, "ms", "p50", lambda r: "")
    assert capsys.readouterr().out == ""

