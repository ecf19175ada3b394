"""`hairtool bench`: the report's structure on a quick run (never its figures or times).

Every knob is present with its reference stated, accuracy knobs' errors fall toward their reference,
looks have no error, exact knobs none either, every time has its spread, the budget table holds the
defaults and the shipped presets on its Pareto front, and the files are written.
"""

from __future__ import annotations

import csv
import json
import math
from itertools import pairwise

import numpy as np
import pytest
from conftest import ASSETS, SAMPLE

from hairtool import bench, bench_preview
from hairtool.api import load
from hairtool.bench import KNOBS, run_bench
from hairtool.recipe import load_recipe


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    rows, written = run_bench(str(SAMPLE), str(out), quick=True, children=1000, assets=str(ASSETS))
    return rows, written, out, json.loads((out / "bench.json").read_text())


def _groups(rows):
    by: dict[tuple[str, str], list] = {}
    for r in rows:
        by.setdefault((r.knob, r.groom), []).append(r)
    return by


def test_every_knob_is_measured_with_its_reference_stated(quick):
    rows, _, out, report = quick
    md = (out / "bench.md").read_text()
    on_sample = {r.knob for r in rows if r.groom == "sample"}
    assert set(KNOBS) == on_sample  # every knob, on the sample at least
    for name, knob in KNOBS.items():
        assert knob.kind in bench.KINDS
        assert knob.reference and knob.timed, name
        assert f"### {name}" in md or name.startswith("coverage"), name
        assert knob.reference in md, name  # the reference is stated in the report
    assert report["knobs"].keys() == KNOBS.keys()
    for (knob, groom), sel in _groups(rows).items():
        assert sum(r.default for r in sel) == 1, (knob, groom)  # exactly one default per knob and groom


def test_accuracy_knobs_converge_looks_and_exact_knobs_have_no_error(quick):
    rows, *_ = quick
    for (knob, groom), sel in _groups(rows).items():
        kind = KNOBS[knob].kind
        errors = [r.error for r in sel]
        if kind == "accuracy":
            assert all(e >= 0 and math.isfinite(e) for e in errors), (knob, groom, errors)
            # rows go from the least to the most accurate setting: the error never grows
            assert all(b <= a * (1 + 1e-9) + 1e-12 for a, b in pairwise(errors)), (knob, groom, errors)
            if len(sel) > 1 and errors[0] > 0:
                assert errors[-1] < errors[0], (knob, groom, errors)
        elif kind == "look":
            assert all(math.isnan(e) for e in errors), (knob, groom)
        elif kind == "exact":
            assert all(e == 0 for e in errors), (knob, groom, errors)


def test_every_time_has_its_spread(quick):
    rows, *_ = quick
    for r in rows:
        assert r.repeats >= 2, (r.knob, r.setting)
        assert r.seconds_min <= r.seconds_q1 <= r.seconds <= r.seconds_q3 <= r.seconds_max, (
            r.knob,
            r.setting,
        )
        assert r.timed == KNOBS[r.knob].timed
    preview = [r for r in rows if KNOBS[r.knob].stage == "preview"]
    assert preview and all(r.gpu_seconds is None or r.gpu_seconds >= 0 for r in preview)


def test_real_assets_are_measured_and_sintel_dense_hair_is_a_reference(quick):
    rows, _, _, report = quick
    if not (ASSETS / "sintel_lite").is_dir():
        pytest.skip(f"real assets not found under {ASSETS}")
    grooms = {s["name"] for s in report["subjects"]}
    assert {"sample", "sintel_lite", "tressfx_ponytail"} <= grooms
    for g in grooms:  # every knob on every groom (the LOD dolly on the baked ones: not Sintel's dense hair)
        want = set(KNOBS) - ({"continuous LOD (dolly-out)"} if g == "sintel_lite" else set())
        assert {r.knob for r in rows if r.groom == g} == want, g
    dense = [r for r in rows if r.knob == "points per child" and r.groom == "sintel_lite"]
    assert dense and all(r.error2 > 0 and "dense hair" in r.error2_unit for r in dense)
    # the weight search matters on Sintel's irregular guides
    assert max(r.error for r in rows if r.knob == "weight search neighbours" and r.groom == "sintel_lite") > 0
    # Sintel's dense hair is linear: the preview's tessellation is exact there
    (sps,) = [r for r in rows if r.knob == "preview samples per span" and r.groom == "sintel_lite"]
    assert sps.error == 0


def test_lod_dolly_holds_the_coverage_and_blends_the_levels(quick):
    """Along the dolly-out both LOD ways cross both level switches and keep the coverage within a few per
    cent of full detail's (the automatic widths); the continuous way passes through fractional levels
    (the blend) and its largest pop is no larger than the discrete levels' by more than the noise of a
    quick run (the pop left in both is the points-per-strand switch at each threshold)."""
    rows, *_ = quick
    knob = "continuous LOD (dolly-out)"
    grooms = {r.groom for r in rows if r.knob == knob}
    assert "sample" in grooms
    for groom in grooms:
        sel = {r.setting: r for r in rows if r.knob == knob and r.groom == groom}
        assert set(sel) == {"full detail", "discrete levels", "continuous (blend)"}, groom
        assert sel["full detail"].error == 0 and sel["full detail"].error2 == 0
        for way in ("discrete levels", "continuous (blend)"):
            r = sel[way]
            levels = [float(v) for v in r.extra.split("levels ", 1)[1].split(";")[0].split()]
            ratios = [float(v) for v in r.extra.split("coverage vs full ", 1)[1].split()]
            assert max(levels) == 2.0 and 1.0 in levels, (groom, way, levels)
            # (within a quarter: at the quick run's 64^2 a far groom's pixels saturate, so fewer, wider
            # strands can cover up to 15 % more than full detail; the full run keeps 0.94-1.00)
            assert all(0.75 < c < 1.25 for c in ratios), f"{groom} {way} {ratios}"
            assert 0 < r.error < 0.1 and 0 < r.error2 < 0.1, (groom, way)
        blend = sel["continuous (blend)"]
        assert blend.default and any(
            0 < lv % 1 < 1 for lv in map(float, blend.extra.split("levels ", 1)[1].split(";")[0].split())
        )
        assert blend.error <= sel["discrete levels"].error + 0.02, groom


def test_budget_table_has_defaults_and_presets_on_the_pareto_front(quick):
    _, _, out, report = quick
    b = report["budget"]
    entries = b["entries"]
    marks = {m for e in entries for m in e["mark"].split(" + ") if m}
    assert {"defaults", "draft", "final"} <= marks
    assert any(e["front"] for e in entries)
    for e in entries:
        assert e["error"] >= 0 and e["seconds_min"] <= e["seconds"] <= e["seconds_max"]
        if {"draft", "final"} & set(e["mark"].split(" + ")):
            # the presets sit on the front: no setting doing no more work in any knob has a lower error
            # (the front without the clock: times are the machine's, not asserted)
            assert e["front_by_work"], e
    labels = {e["label"] for e in entries if e["front"]}
    assert all(not row["best"] or row["best"] in labels for row in b["budgets"])
    md = (out / "bench.md").read_text()
    assert "## Budget table" in md and "Pareto front" in md and "sample_assets/preset_draft.toml" in md
    with open(out / "pareto.csv") as f:
        assert len(list(csv.DictReader(f))) == len(entries)


def test_files_are_written(quick):
    rows, written, out, _ = quick
    assert written[0] == str(out / "bench.md")
    with open(out / "bench.csv") as f:
        assert len(list(csv.DictReader(f))) == len(rows)
    pngs = {p.rsplit("/", 1)[1] for p in written if p.endswith(".png")}
    assert {"coverage.png", "pareto.png"} <= pngs
    assert len(pngs) == len({r.knob for r in rows}) + 2
    assert all((out / p).stat().st_size > 1000 for p in pngs)


def test_the_files_are_written_again_from_bench_json(quick, tmp_path):
    """python -m hairtool.bench_report BENCH.json OUT: the same report without measuring."""
    from hairtool.bench_report import load_report, write_outputs

    _, _, out, _ = quick
    write_outputs(load_report(str(out / "bench.json")), str(tmp_path))
    assert (tmp_path / "bench.md").read_text() == (out / "bench.md").read_text()
    assert (tmp_path / "bench.csv").read_text() == (out / "bench.csv").read_text()


def test_the_presets_are_valid_recipes_with_valid_preview_settings():
    found = bench_preview.presets()
    assert set(found) == {"draft", "final"}
    for name, p in found.items():
        recipe = load_recipe(bench.SAMPLE_ASSETS + "/" + p["file"].split("/", 1)[1])
        assert recipe.preview.samples == p["preview"]["samples"], name
        assert {"shadow_taps", "shadow_resolution"} <= set(p["preview"]), name


def test_bench_assets_folder_that_is_missing_is_a_usage_error(cli, tmp_path):
    result = cli("bench", "--quick", "--out", tmp_path / "out", "--assets", tmp_path / "missing")
    assert result.exit_code == 2 and "--assets" in result.output
    assert not (tmp_path / "out").exists()


def test_default_groom_is_generated_where_the_repository_sample_is_absent(tmp_path, monkeypatch):
    """An installed hairtool has no sample_assets/: bench generates the same sample groom."""
    assert bench.default_groom(str(tmp_path)) == str(SAMPLE)  # in the repository: its file
    monkeypatch.setattr(bench, "SAMPLE_ASSETS", str(tmp_path / "missing"))
    path = bench.default_groom(str(tmp_path))
    assert path == str(tmp_path / "sample_groom.usda")
    made, _ = load(path)
    ref, _ = load(str(SAMPLE))
    assert made.guides.num_curves == ref.guides.num_curves == 300
    np.testing.assert_array_equal(made.guides.counts, ref.guides.counts)
    np.testing.assert_array_equal(made.guides.points, ref.guides.points)
    np.testing.assert_array_equal(made.scalp.vertices, ref.scalp.vertices)
    np.testing.assert_array_equal(made.scalp.triangles, ref.scalp.triangles)
    assert (tmp_path / "sample_groom.usda").read_bytes() == SAMPLE.read_bytes()
