"""Smoke test of bench/bench_scale.py: the interleaved table and the memory table print every shape (tiny N)."""

from __future__ import annotations

import pytest

from bench import bench_scale


def small_poc(monkeypatch):
    """The PoC row with 2 worlds instead of 64, so the smoke tests stay fast."""
    shapes = bench_scale.shapes

    def smaller(agents, no_limits=False):
        table = shapes(agents, no_limits)
        table["N=10 PoC"] = (10, 2, [])
        return table

    monkeypatch.setattr(bench_scale, "shapes", smaller)


def test_timing_table_lists_every_shape(capsys, monkeypatch):
    small_poc(monkeypatch)
    bench_scale.main(["--agents", "20", "--rounds", "1"])
    out = capsys.readouterr().out
    for shape in ("| N=10 PoC | ", "| N=20 kNN | ", "| N=20 radius | "):
        assert shape in out, out
    assert "| N=10 PoC | " in out and " | 1.00 | " in out  # the PoC is the reference of the ratios


def test_shapes_use_the_poc_density():
    table = bench_scale.shapes(10000, no_limits=True)
    assert list(table) == [
        "N=10 PoC",
        "N=10000 kNN",
        "N=10000 kNN, no limits",
        "N=10000 radius",
        "N=10000 radius, no limits",
    ]
    assert table["N=10000 kNN, no limits"][2][-2:] == bench_scale.NO_LIMITS
    N, B, overrides = table["N=10000 radius"]
    assert (N, B) == (10000, 1)
    assert "env.options.world_size=379.4733192202055" in overrides and "env.options.radius=2.0" in overrides


def test_bad_arguments_are_one_line_errors():
    with pytest.raises(SystemExit, match="--agents"):
        bench_scale.main(["--agents", "1"])


@pytest.mark.slow
def test_memory_table_runs_each_shape_in_its_own_process(capsys, monkeypatch):
    small_poc(monkeypatch)
    bench_scale.main(["--memory", "--agents", "20", "--iterations", "1", "--eval-episodes", "1"])
    out = capsys.readouterr().out
    assert out.count(" | 1 | ") == 3, out  # three shapes, one evaluation world each
