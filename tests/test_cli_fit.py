"""`brdf-fit fit` through typer's CliRunner: table, JSON, report, selection, USD, failures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import plain_output
from typer.testing import CliRunner

from brdf import get_model
from fitting import Samples, plans, save
from fitting.cli import app
from fitting.result import load_results

runner = CliRunner()


def _write_lambert(path, albedo):
    plan = plans.uniform(1000, seed=5)
    value = np.tile(np.asarray(albedo) / np.pi, (len(plan), 1))
    assert get_model("lambert").num_params == 3
    save(Samples(plan.wi, plan.wo, value, plan.weight, {"source": path.name}), path)


def test_fit_command_writes_everything_and_reports_a_bad_file(tmp_path):
    _write_lambert(tmp_path / "red.npz", [0.8, 0.2, 0.1])
    _write_lambert(tmp_path / "grey.npz", [0.4, 0.4, 0.4])
    (tmp_path / "broken.npz").write_text("not a samples file")
    out, report, usd = tmp_path / "fits.json", tmp_path / "report", tmp_path / "fitted.usda"
    r = runner.invoke(app, [
        "fit", str(tmp_path / "red.npz"), str(tmp_path / "broken.npz"), str(tmp_path / "grey.npz"),
        "--model", "lambert", "--model", "phong+lambert", "--starts", "2",
        "-o", str(out), "--report", str(report), "--select", "--usd", str(usd),
        "--no-progress",
    ])
    assert r.exit_code == 1, r.output  # one file failed, the others went on
    assert "broken.npz" in r.output
    assert "selected for red.npz: lambert" in r.output
    results = load_results(out)
    assert len(results) == 4  # 2 good files x 2 models
    red = next(x for x in results if x.model == "lambert" and x.source.endswith("red.npz"))
    np.testing.assert_allclose(red.params["albedo"], [0.8, 0.2, 0.1], rtol=1e-3)
    text = (report / "report.md").read_text()
    assert "speed_vs_error.png" in text and "**failed**" in text
    assert (report / "speed_vs_error.png").stat().st_size > 0
    assert len(list(report.glob("lobes_*.png"))) == 2
    assert 'info:id = "brdf:lambert"' in usd.read_text()
    json.loads(out.read_text())


def test_fit_command_writes_the_materialx_surface_it_is_asked_for(tmp_path):
    """`--mtlx-surface standard_surface`: the layer's MaterialX variant and the `.mtlx`
    document hold Standard Surface only; a value that is not a surface is refused."""
    from pxr import Usd

    from common import mtlx

    _write_lambert(tmp_path / "grey.npz", [0.4, 0.4, 0.4])
    usd = tmp_path / "fitted.usda"
    r = runner.invoke(app, ["fit", str(tmp_path / "grey.npz"), "--model", "lambert",
                            "--starts", "1", "--usd", str(usd), "--no-progress",
                            "--mtlx-surface", "standard_surface"])
    assert r.exit_code == 0, r.output
    stage = Usd.Stage.Open(str(usd))
    prim = stage.GetPrimAtPath("/Materials/grey")
    variants = prim.GetVariantSets().GetVariantSet("mtlxSurface")
    assert variants.GetVariantNames() == ["standard_surface"]
    doc = mtlx.read_document(usd.with_suffix(".mtlx"))
    assert [n.getCategory() for n in doc.getNodes() if n.getType() == "surfaceshader"] == [
        "standard_surface"]
    r = runner.invoke(app, ["fit", str(tmp_path / "grey.npz"), "--mtlx-surface", "phong"])
    assert r.exit_code == 2 and "--mtlx-surface" in plain_output(r)


@pytest.mark.parametrize(("args", "option", "message"), [
    (["--model", "nonsense"], "--model", "unknown model"),
    (["--model", "ggx+ggx"], "--model", "repeats a lobe"),
    (["--solver", "nonsense"], "--solver", "unknown solver"),
    (["--loss", "nonsense"], "--loss", "unknown loss"),
])
def test_fit_command_rejects_a_name_it_cannot_use_naming_the_option(tmp_path, args, option,
                                                                    message):
    _write_lambert(tmp_path / "a.npz", [0.5, 0.5, 0.5])
    r = runner.invoke(app, ["fit", str(tmp_path / "a.npz"), *args])
    assert r.exit_code == 2, r.output
    assert message in plain_output(r) and option in plain_output(r)


# -- a batch keeps its good work ------------------------------------------------------------


def _bad_files(tmp_path) -> dict:
    """Samples files that cannot be read, each for a different reason."""
    good = tmp_path / "good.npz"
    _write_lambert(good, [0.5, 0.5, 0.5])
    with np.load(good) as data:
        members = {k: data[k] for k in data.files if k != "version"}
    noversion = tmp_path / "noversion.npz"
    np.savez(noversion, **members)
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:2000])
    return {"noversion": noversion, "empty": empty, "truncated": truncated}


@pytest.mark.parametrize("kind", ["noversion", "empty", "truncated"])
def test_one_bad_file_never_loses_the_others(tmp_path, kind):
    _write_lambert(tmp_path / "a.npz", [0.8, 0.2, 0.1])
    bad = _bad_files(tmp_path)[kind]
    out = tmp_path / "fits.json"
    r = runner.invoke(app, ["fit", str(tmp_path / "a.npz"), str(bad), "--model", "lambert",
                            "--starts", "2", "-o", str(out), "--no-progress"])
    assert r.exit_code == 1, r.output
    assert f"failed: {bad}: " in r.output and "Traceback" not in r.output
    results = load_results(out)
    assert [x.source for x in results] == [str(tmp_path / "a.npz")]


def test_select_with_a_file_whose_fits_all_failed_keeps_the_others(tmp_path, monkeypatch):
    """`fit_files(select=True)`: a file whose every fit failed is reported, the others are
    selected and kept (the select step never aborts the batch)."""
    from fitting import batch, units

    _write_lambert(tmp_path / "a.npz", [0.8, 0.2, 0.1])
    _write_lambert(tmp_path / "b.npz", [0.3, 0.3, 0.3])
    real = units.fit_batch

    def half_failed(model, sets, **options):
        results = real(model, sets, **options)
        results[1].status, results[1].losses = "failed", {k: float("inf") for k in
                                                           results[1].losses}
        return results

    monkeypatch.setattr(units, "fit_batch", half_failed)
    files = batch.fit_files([tmp_path / "a.npz", tmp_path / "b.npz"], ["lambert"], starts=2,
                            select=True, progress=False)
    assert files[0].ok and files[0].selection.best.model == "lambert"
    assert not files[1].ok and "selection: no lm fit succeeded" in files[1].error
    chosen, skipped = batch.exportable(files)
    assert list(chosen) == ["a"] and "b.npz: no fit succeeded" in skipped[0]


# -- a fit's status tells the truth ---------------------------------------------------------


@pytest.mark.parametrize("level", [1e30, 1e300, 1e-300])
def test_values_out_of_range_are_scaled_and_not_exported(tmp_path, level):
    plan = plans.uniform(400, seed=2)
    path = tmp_path / "far.npz"
    save(Samples(plan.wi, plan.wo, np.full((400, 3), 0.5 / np.pi * level), plan.weight), path)
    out, usd = tmp_path / "fits.json", tmp_path / "far.usda"
    r = runner.invoke(app, ["fit", str(path), "--model", "lambert", "--starts", "2",
                            "-o", str(out), "--usd", str(usd), "--no-progress"])
    assert r.exit_code == 1, r.output  # asked for a USD layer that cannot be written
    assert "not exported" in r.output and "divided by" in r.output and not usd.exists()
    (result,) = load_results(out)
    assert result.status == "successful" and not result.failed
    assert np.isfinite(result.value) and result.value < 1e-6
    np.testing.assert_allclose(np.asarray(result.params["albedo"]) * result.scale,
                               0.5 * level, rtol=1e-4)
    assert any(flag.startswith("scaled") for flag in result.flags)


def test_a_failed_fit_is_never_exported_and_exits_non_zero(tmp_path, monkeypatch):
    from fitting import units

    _write_lambert(tmp_path / "a.npz", [0.8, 0.2, 0.1])
    real = units.fit_batch

    def failing(model, sets, **options):
        results = real(model, sets, **options)
        for r in results:
            r.status, r.converged = "failed", False
        return results

    monkeypatch.setattr(units, "fit_batch", failing)
    usd = tmp_path / "m.usda"
    r = runner.invoke(app, ["fit", str(tmp_path / "a.npz"), "--model", "lambert", "--starts",
                            "2", "--usd", str(usd), "--no-progress"])
    assert r.exit_code == 1 and "lambert / lm: failed" in r.output
    assert not usd.exists()


def test_results_json_is_strict(tmp_path):
    """Non-finite numbers are null, their JSON Pointers in `nonfinite`; reading restores."""
    _write_lambert(tmp_path / "a.npz", [0.8, 0.2, 0.1])
    out = tmp_path / "fits.json"
    r = runner.invoke(app, ["fit", str(tmp_path / "a.npz"), "--model", "lambert+phong",
                            "--starts", "2", "-o", str(out), "--no-progress"])
    assert r.exit_code == 0, r.output

    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    (d,) = json.loads(out.read_text(), parse_constant=refuse)
    (result,) = load_results(out)
    assert d["nonfinite"], d  # phong's exponent is undetermined by Lambertian data
    for pointer, name in d["nonfinite"].items():
        field, key, *index = pointer.strip("/").split("/")
        value = getattr(result, field)[key]
        value = value[int(index[0])] if index else value
        assert str(value) == name


# -- outputs never destroy inputs; refused before the work ----------------------------------


@pytest.mark.parametrize("option", ["-o", "--usd"])
def test_an_output_that_is_an_input_is_refused(tmp_path, option):
    path = tmp_path / "in.npz"
    _write_lambert(path, [0.5, 0.5, 0.5])
    before = path.read_bytes()
    r = runner.invoke(app, ["fit", str(path), "--model", "lambert", option, str(path)])
    assert r.exit_code == 2 and "refusing to overwrite an input" in plain_output(r)
    assert path.read_bytes() == before


@pytest.mark.parametrize("case", ["missing directory", "directory", "same file"])
def test_bad_outputs_are_refused_before_fitting(tmp_path, case):
    path = tmp_path / "in.npz"
    _write_lambert(path, [0.5, 0.5, 0.5])
    args = {"missing directory": ["-o", str(tmp_path / "nowhere" / "f.json")],
            "directory": ["-o", str(tmp_path)],
            "same file": ["-o", str(tmp_path / "x"), "--usd", str(tmp_path / "x")]}[case]
    r = runner.invoke(app, ["fit", str(path), "--model", "lambert", "--no-progress", *args])
    assert r.exit_code == 2, r.output
    assert "| file |" not in r.output  # refused before anything was fitted
    assert {"missing directory": "does not exist", "directory": "is a directory",
            "same file": "are the same file"}[case] in plain_output(r)


# -- option values and formats --------------------------------------------------------------


@pytest.mark.parametrize("args", [["--starts", "0"], ["--starts", "-3"],
                                  ["--tolerance", "-5"], ["--tolerance", "nan"],
                                  ["--tolerance", "inf"], ["--max-memory", "lots"]])
def test_option_values_are_checked_at_parse_time(tmp_path, args):
    path = tmp_path / "a.npz"
    _write_lambert(path, [0.5, 0.5, 0.5])
    r = runner.invoke(app, ["fit", str(path), "--model", "lambert", *args])
    assert r.exit_code == 2, r.output
    assert args[0] in plain_output(r)
    assert ("not a memory size" if args[0] == "--max-memory" else "Invalid value") in plain_output(r)


def test_too_many_starts_are_refused_with_the_estimate(tmp_path):
    path = tmp_path / "a.npz"
    _write_lambert(path, [0.5, 0.5, 0.5])
    r = runner.invoke(app, ["fit", str(path), "--model", "lambert", "--starts", "100000000",
                            "--max-memory", "16G", "--no-progress"])  # 26 GiB needed
    assert r.exit_code == 1
    text = plain_output(r)
    assert f"failed: {path}: lambert / lm: MemoryLimitError: fitting lambert" in r.output
    assert "from 100000000 starts needs about" in text and "GiB" in text
    r = runner.invoke(app, ["fit", str(path), "--model", "lambert", "--starts", "2",
                            "--max-memory", "1K", "--no-progress"])
    assert r.exit_code == 1 and "the limit set by --max-memory" in plain_output(r)


def test_fit_and_inspect_read_csv_and_merl(tmp_path):
    from fitting import csv_format, merl

    s_path = tmp_path / "a.npz"
    _write_lambert(s_path, [0.6, 0.4, 0.2])
    from fitting import load

    csv_format.save(load(s_path), tmp_path / "a.csv")
    table = np.broadcast_to((np.array([0.6, 0.4, 0.2]) / np.pi)[:, None, None, None],
                            (3, *merl.CELLS))
    merl.write_table(tmp_path / "m.binary", table)
    r = runner.invoke(app, ["inspect", str(tmp_path / "m.binary")])
    assert r.exit_code == 0, r.output
    assert '"kind": "merl"' in r.output and "rho_hh" in r.output
    r = runner.invoke(app, ["fit", str(tmp_path / "a.csv"), "--model", "lambert", "--starts",
                            "2", "-o", str(tmp_path / "f.json"), "--no-progress"])
    assert r.exit_code == 0, r.output
    (result,) = load_results(tmp_path / "f.json")
    np.testing.assert_allclose(result.params["albedo"], [0.6, 0.4, 0.2], rtol=1e-3)


def test_convert_command(tmp_path):
    from fitting import load

    s_path = tmp_path / "a.npz"
    _write_lambert(s_path, [0.6, 0.4, 0.2])
    r = runner.invoke(app, ["convert", str(s_path), str(tmp_path / "a.csv")])
    assert r.exit_code == 0 and "(npz) ->" in r.output and "(csv)" in r.output
    r = runner.invoke(app, ["convert", str(tmp_path / "a.csv"), str(tmp_path / "b.dat"),
                            "--to", "npz"])
    assert r.exit_code == 0, r.output
    assert np.array_equal(load(tmp_path / "b.dat").value, load(s_path).value)
    r = runner.invoke(app, ["convert", str(s_path), str(s_path)])
    assert r.exit_code == 2 and "refusing to overwrite an input" in plain_output(r)
    r = runner.invoke(app, ["convert", str(s_path), str(tmp_path / "c.txt")])
    assert r.exit_code == 2 and "cannot tell the format" in plain_output(r)
    r = runner.invoke(app, ["convert", str(tmp_path / "none.npz"), str(tmp_path / "c.csv")])
    assert r.exit_code == 1 and "none.npz: no such samples file" in r.output


# -- hostile input, round three -------------------------------------------------------------


def test_deep_metadata_and_a_bad_cache_entry_lose_no_good_work(tmp_path):
    """A samples file whose metadata JSON is nested 200,000 deep is one failed file of the
    batch (exit 1, the file named); the good file is fitted and written. A cache entry that
    holds `[]` is recomputed (with a warning naming it), not the end of the batch."""
    from conftest import digests

    good, deep = tmp_path / "good.npz", tmp_path / "deep.npz"
    _write_lambert(good, [0.5, 0.4, 0.3])
    with np.load(good) as data:
        members = {k: data[k] for k in data.files}
    np.savez(deep, **{**members, "meta": np.array("[" * 200_000 + "]" * 200_000)})
    before = digests([good, deep])
    cache, out = tmp_path / "cache", tmp_path / "fits.json"
    args = ["fit", str(good), "--model", "lambert", "--starts", "2", "--no-progress",
            "--cache", str(cache)]
    r = runner.invoke(app, [*args, str(deep), "-o", str(out)])
    assert r.exit_code == 1, r.output
    assert f"failed: {deep}: meta: not valid JSON (JSON nested deeper than 64 levels)" \
        in plain_output(r)
    (fit,) = load_results(out)
    np.testing.assert_allclose(fit.params["albedo"], [0.5, 0.4, 0.3], rtol=1e-3)
    (entry,) = cache.rglob("*.json")
    entry.write_text("[]")
    with pytest.warns(UserWarning, match=f"cache file {entry} does not load .*expected a "
                                         "list of 1 fits, found 0"):
        r = runner.invoke(app, [*args, "-o", str(tmp_path / "again.json")])
    assert r.exit_code == 0, r.output
    assert load_results(tmp_path / "again.json")[0].params == fit.params
    assert digests([good, deep]) == before


def test_cache_that_is_a_file_is_refused_before_the_fit(tmp_path):
    _write_lambert(tmp_path / "a.npz", [0.5, 0.5, 0.5])
    (tmp_path / "cache").write_text("not a directory")
    r = runner.invoke(app, ["fit", str(tmp_path / "a.npz"), "--model", "lambert", "-o",
                            str(tmp_path / "fits.json"), "--cache", str(tmp_path / "cache")])
    assert r.exit_code == 2 and "--cache" in plain_output(r)
    assert "exists and is not a directory" in plain_output(r)
    assert not (tmp_path / "fits.json").exists()


def test_report_escapes_the_names_of_files(tmp_path):
    """`fit --report`: a file named like an HTML element goes into `report.md` as text that
    no Markdown viewer turns into an element (`common.markdown.escape`)."""
    hostile = tmp_path / '"><img src=x onerror=alert(1)>.csv'
    hostile.write_text("not, a, samples, file\n")
    r = runner.invoke(app, ["fit", str(hostile), "--model", "lambert", "--report",
                            str(tmp_path / "report"), "--no-progress"])
    assert r.exit_code == 1
    page = (tmp_path / "report" / "report.md").read_text()
    assert "**failed**" in page and "&lt;img src=x onerror=alert\\(1\\)&gt;.csv" in page
    assert "<img" not in page and '">' not in page


@pytest.mark.parametrize("address", ["not a url", "foo://bar:1", "tcp://host:99999"])
def test_malformed_cluster_addresses_are_named(tmp_path, address):
    """A malformed `--cluster` is a usage error of `--cluster` (not of `--loss`), before
    Dask is asked."""
    r = runner.invoke(app, ["fit", str(tmp_path / "a.npz"), "--cluster", address])
    assert r.exit_code == 2 and "Invalid value for --cluster" in plain_output(r)
    assert "--loss" not in plain_output(r)


def test_more_workers_than_the_machine_holds_are_refused(tmp_path):
    from common.cluster import max_workers

    r = runner.invoke(app, ["fit", str(tmp_path / "a.npz"), "--workers", "1000"])
    assert r.exit_code == 2
    assert f"--workers 1000: this machine can hold at most {max_workers()} worker" \
        in plain_output(r)


def test_fit_whose_optimum_lies_outside_the_domain_ends_on_the_bound_and_is_written(tmp_path):
    """Samples 15 % brighter than any conductor with reflectivity 0.95 and edge tint 0 can
    be: the unconstrained optimum has a reflectivity above 1. The fit ends on the bound
    (within the domain), says so in `on_bound`, and its results, JSON and USD layer, are
    written (a conductor at that edge of the box has `eta` near 80, which the model once
    refused, losing the fit)."""
    from brdf import GGX, Conductor

    plan = plans.uniform(2000, seed=3)
    model = GGX(0.2, fresnel=Conductor.from_reflectivity(np.full(3, 0.95, np.float32),
                                                         np.zeros(3, np.float32)))
    value = 1.15 * np.asarray(model.eval(plan.wi.astype(np.float32), plan.wo.astype(np.float32)))
    path = tmp_path / "bright.npz"
    save(Samples(plan.wi, plan.wo, value, plan.weight, {"source": path.name}), path)
    out, usd = tmp_path / "fits.json", tmp_path / "fitted.usda"
    r = runner.invoke(app, ["fit", str(path), "--model", "ggx-conductor", "--starts", "2",
                            "-o", str(out), "--usd", str(usd), "--no-progress"])
    assert r.exit_code == 0, r.output
    (result,) = load_results(out)
    assert {f"reflectivity[{i}]" for i in range(3)} <= set(result.on_bound), result.summary()
    assert np.all(np.asarray(result.params["reflectivity"]) <= 1.0)
    assert np.all(np.asarray(result.params["reflectivity"]) > 0.99), result.summary()
    result.brdf()  # the model accepts what the fit reports
    assert 'info:id = "brdf:ggx-conductor"' in usd.read_text()
