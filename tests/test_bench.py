"""`hairtool bench`: every knob measured, errors shrink as accuracy grows, table/CSV/plots written."""

from __future__ import annotations

import csv
from itertools import pairwise

from conftest import SAMPLE

from hairtool.bench import run_bench


def test_bench_quick_sweep_writes_table_csv_and_plots(tmp_path):
    rows, written = run_bench(str(SAMPLE), str(tmp_path), quick=True, children=1000)
    knobs = {r.knob for r in rows}
    assert {
        "samples per span",
        "root placement",
        "weight search neighbours",
        "points per child",
        "precision",
        "LOD level",
    } <= knobs
    for knob in knobs:  # exactly one default per knob
        assert sum(r.default for r in rows if r.knob == knob) == 1, knob
    by = {k: [r for r in rows if r.knob == k] for k in knobs}
    spans = [r.error for r in by["samples per span"]]
    assert all(a > b for a, b in pairwise(spans)), spans  # converges toward the exact curve
    points = [r.error for r in by["points per child"]]
    assert points[0] > points[2] > points[-1]
    placement = {r.setting: r.error for r in by["root placement"]}
    assert placement["stratified"] < placement["random"]
    lod = [r.error for r in by["LOD level"]]
    assert lod[0] == 0 and all(a < b for a, b in pairwise(lod))
    assert (tmp_path / "bench.md").read_text().count("**default**") == len(knobs)
    with open(tmp_path / "bench.csv") as f:
        assert len(list(csv.DictReader(f))) == len(rows)
    pngs = [p for p in written if p.endswith(".png")]
    assert len(pngs) == len(knobs) and all((tmp_path / p).stat().st_size > 1000 for p in pngs)
