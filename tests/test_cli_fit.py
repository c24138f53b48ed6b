"""`brdf-fit fit` through typer's CliRunner: table, JSON, report, selection, USD, failures."""

from __future__ import annotations

import json

import numpy as np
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


def test_fit_command_rejects_an_unknown_model(tmp_path):
    _write_lambert(tmp_path / "a.npz", [0.5, 0.5, 0.5])
    r = runner.invoke(app, ["fit", str(tmp_path / "a.npz"), "--model", "nonsense"])
    assert r.exit_code == 2
    assert "unknown model" in r.output
