"""benchmarks/exact_speed.py's options and table on made-up results: no process is started, nothing timed."""

from __future__ import annotations

import csv
import importlib.util
import sys
from pathlib import Path

import pytest

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "exact_speed.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("exact_speed", PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod          # dataclasses look their module up
    try:
        spec.loader.exec_module(mod)      # the module imports neither torch nor ccrlib at the top
        yield mod
    finally:
        del sys.modules[spec.name]


def test_options(bench):
    args = bench.parse_args([])
    assert (args.old, args.repeats, args.levels, args.loaded, args.batch) == ("c06004b", 3, 11, bench.N_LOADED,
                                                                             bench.N_BATCH)
    assert args.only == list(bench.GROUPS)
    quick = bench.parse_args(["--quick", "--only", "paper, grid", "--batch", "7"])
    assert (quick.levels, quick.loaded, quick.batch, quick.only) == (5, bench.N_LOADED_QUICK, 7, ["paper", "grid"])
    for bad in (["--only", "paper,nonsense"], ["--repeats", "0"], ["--loaded", "0"]):
        with pytest.raises(SystemExit):
            bench.parse_args(bad)


def fake(rows, scale: float, threads: int) -> dict:
    """A worker's result: every figure 1 ms (the grid 1 s) times scale; Rao's loaded ones missing."""
    res = {r.key: (1.0 if r.unit == "s" else 1e-3) * scale for r in rows if not r.key.startswith("rao_l")}
    return dict(res, threads=threads, errors={"rao_loads": "AttributeError: ccrlib has no load_platform"})


def test_table(bench, tmp_path):
    R = bench.ROWS
    results = {"old": {bench.ONE: [fake(R, 1.0, 1)] * 2, bench.DEFAULT: [fake(R, 2.0, 2)]},
               "new": {bench.ONE: [fake(R, 1.2, 1), fake(R, 0.4, 1)], bench.DEFAULT: [fake(R, 0.8, 2)]}}
    table = bench.build_table(results, list(bench.GROUPS), 11, 10, 20)
    by = {(e["key"], e["threads"]): e for e in table}
    paper = by[("paper_warm", bench.ONE)]         # new: median of 1.2 and 0.4 ms = 0.8 ms
    assert paper["new"] == pytest.approx(0.8e-3) and paper["ratio"] == pytest.approx(0.8)
    assert paper["verdict"] == "ok" and paper["goal_verdict"] == "MISSED"       # goal 0.5 ms
    assert by[("paper_warm", bench.DEFAULT)]["ratio"] == pytest.approx(0.4)
    assert by[("rao_l_cold", bench.ONE)]["verdict"] == "n/a"
    assert ("import", bench.DEFAULT) not in by and ("grid", bench.DEFAULT) not in by
    assert "11^4 grid" in by[("grid", bench.ONE)]["label"] and "batch of 20" in by[("rao_batch", bench.ONE)]["label"]

    lines = bench.format_table(table)
    assert len(lines) == len(table) + 1
    assert any("n/a" in line and "Rao, tensions + tip loads, cold (median of 10)" in line for line in lines)
    check = bench.threads_check(table)
    assert any("paper chain, warm" in line and "2.000" in line and "1.000" in line for line in check)

    table[0]["ratio"] = 1.2                        # a SLOWER figure still writes
    out = tmp_path / "t.csv"
    bench.write_csv(out, table)
    rows = list(csv.reader(out.open()))
    assert rows[0][:3] == ["figure", "threads", "old_s"] and len(rows) == len(table) + 1
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]     # no temporary file left
