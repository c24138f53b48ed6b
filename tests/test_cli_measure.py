"""`brdf-fit measure` and `brdf-fit inspect`, through typer's CliRunner."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import plain_output
from typer.testing import CliRunner

from fitting import load
from fitting.cli import app

pytestmark = pytest.mark.mitsuba

GOLD = '{"type": "roughconductor", "distribution": "ggx", "alpha": 0.1, "material": "Au"}'
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_measure_eval_uniform(tmp_path):
    out = tmp_path / "gold.npz"
    r = run(
        "measure",
        "--bsdf",
        GOLD,
        "--plan",
        "uniform",
        "--count",
        2000,
        "--mode",
        "eval",
        "--seed",
        0,
        "-o",
        out,
    )
    assert r.exit_code == 0, r.output
    assert r.output.startswith("kept 2000 samples, dropped 0, value in [") and str(out) in r.output
    s = load(out)
    assert len(s) == 2000 and s.meta["plan"] == {"name": "uniform", "count": 2000, "seed": 0}
    assert s.meta["source"]["plugin"]["material"] == "Au" and s.meta["seed"] == 0


def test_measure_grids_and_our_model(tmp_path):
    r = run(
        "measure",
        "--model",
        "lambert",
        "--params",
        '{"albedo": [0.5, 0.5, 0.5]}',
        "--plan",
        "gonio",
        "--steps",
        "15,90,15,90",
        "-o",
        tmp_path / "g.npz",
    )
    assert r.exit_code == 0, r.output
    s = load(tmp_path / "g.npz")
    assert len(s) == 6 * 4 * 6 * 4 and np.allclose(s.value, 0.5 / np.pi, rtol=1e-6)
    r = run(
        "measure",
        "--bsdf",
        GOLD,
        "--plan",
        "halfdiff",
        "--cells",
        "10,10,20",
        "-o",
        tmp_path / "h.npz",
    )
    assert r.exit_code == 0, r.output
    s = load(tmp_path / "h.npz")
    assert s.meta["plan"]["cells"] == [10, 10, 20]
    assert f"dropped {s.meta['dropped']['below_horizon']} (below_horizon" in r.output


def test_measure_image_writes_exr_beside(tmp_path):
    out = tmp_path / "white.npz"
    r = run(
        "measure",
        "--bsdf",
        '{"type": "diffuse"}',
        "--mode",
        "image",
        "--lights",
        2,
        "--resolution",
        16,
        "--spp",
        4,
        "--no-progress",
        "-o",
        out,
    )
    assert r.exit_code == 0, r.output
    assert "(+2 images)" in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "white.npz",
        "white_light00.exr",
        "white_light01.exr",
    ]
    s = load(out)
    assert s.meta["mode"] == "image" and s.meta["spp"] == 4 and s.meta["plan"]["resolution"] == 16


@pytest.mark.parametrize(
    "args, message",
    [
        (["--bsdf", "{oops"], "not a JSON plugin dict"),
        (["--bsdf", GOLD, "--model", "ggx"], "give exactly one of --bsdf and --model"),
        (["--bsdf", GOLD, "--plan", "grid"], "unknown plan 'grid'"),
        (["--bsdf", GOLD, "--mode", "photo"], "unknown mode 'photo'"),
        (["--bsdf", GOLD, "--plan", "gonio", "--steps", "5,30,5"], "expected 4 numbers"),
        (["--bsdf", '{"type": "nope"}'], "Mitsuba cannot load the plugin source"),
        (["--bsdf", "missing.xml"], "no such Mitsuba XML file"),
    ],
)
def test_measure_errors_write_nothing(tmp_path, args, message):
    out = tmp_path / "x.npz"
    r = run("measure", *args, "-o", out)
    assert r.exit_code != 0
    assert message in " ".join(r.output.split())
    assert list(tmp_path.iterdir()) == []


def test_inspect_prints_and_plots(tmp_path):
    out = tmp_path / "gold.npz"
    assert (
        run(
            "measure", "--bsdf", GOLD, "--plan", "gonio", "--steps", "5,90,5,30", "-o", out
        ).exit_code
        == 0
    )
    r = run("inspect", out, "--plot", tmp_path / "gold.png")
    assert r.exit_code == 0, r.output
    meta_text = r.output[r.output.index("{") : r.output.index("statistics:")]
    assert json.loads(meta_text)["plan"]["name"] == "gonio"
    for row in ("samples", "theta_i", "weight sum", "value max", "rho_hh"):
        assert f"  {row}" in r.output
    assert "1.0000 (2pi)^2" in r.output
    shown = int(r.output.split("plot: ")[1].split()[0])
    assert shown > 50
    assert (tmp_path / "gold.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = run("inspect", tmp_path / "none.npz")
    assert r.exit_code == 1 and "none.npz: no such samples file" in r.output


@pytest.mark.parametrize(
    "args, message",
    [
        (["--count", "1000000000000"], "the uniform plan of 1e+12 pairs needs about"),
        (["--plan", "gonio", "--steps", "0.01,0.01,0.01,0.01"], "the gonio plan of 1.05e+17 pairs"),
        (["--plan", "halfdiff", "--cells", "10000,10000,10000"], "the halfdiff plan of 1e+12"),
        (["--mode", "image", "--resolution", "100000"], "100000 x 100000 pixels) needs about"),
        (["--mode", "image", "--lights", "100000000"], "(100000000 lights, 128 x 128 pixels)"),
        (["--mode", "image", "--spp", "100000000"], "1.64e+12 camera samples per light"),
        (["--max-memory", "1M"], "more than the limit set by --max-memory (1 MiB)"),
    ],
)
def test_sizes_are_checked_before_allocating(tmp_path, args, message):
    """(A limit of 64 GiB unless the case sets one, so that the outcome does not depend on
    the machine's memory.)"""
    out = tmp_path / "x.npz"
    limit = [] if "--max-memory" in args else ["--max-memory", "64G"]
    r = run("measure", "--bsdf", GOLD, *args, *limit, "--no-progress", "-o", out)
    assert r.exit_code == 1, r.output
    assert message in plain_output(r) and "Traceback" not in r.output
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "args, option, message",
    [
        (["--model", "nonsense"], "--model", "unknown model 'nonsense'"),
        (["--model", "ggx", "--params", '{"alpha": -1}'], "--params",
         "parameter 'GGX.alpha_u' = -1.0 is outside its domain"),
        (["--model", "ggx", "--params", "[1, 2]"], "--params", "must be a JSON object"),
        (["--model", "ggx", "--params", '{"beta": 1}'], "--params", "unknown ['beta']"),
        (["--model", "ggx", "--params", "{oops"], "--params", "not valid JSON"),
        (["--bsdf", GOLD, "--count", "0"], "--count", "greater than or equal to 1"),
        (["--bsdf", GOLD, "--spp", "-1"], "--spp", "greater than or equal to 1"),
        (["--bsdf", GOLD, "-o", "x.txt"], "--output", "cannot tell the format"),
    ],
)
def test_model_and_option_errors_are_plain_usage_errors(tmp_path, args, option, message):
    r = run("measure", *args, "-o", tmp_path / "x.npz") if "-o" not in args else \
        run("measure", *args)
    assert r.exit_code == 2, r.output
    text = plain_output(r)
    assert option in text and message in text, text
    assert "Traceback" not in r.output and "File \"" not in r.output


def test_measure_writes_the_format_of_the_extension_and_never_its_input(tmp_path):
    r = run("measure", "--model", "lambert", "--count", 200, "-o", tmp_path / "l.csv")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "l.csv").read_text().startswith("# meta: {")
    xml = tmp_path / "bsdf.xml"
    xml.write_text('<bsdf version="3.0.0" type="diffuse"/>')
    link = tmp_path / "link.npz"  # the same file as the input, through a link
    link.symlink_to(xml)
    r = run("measure", "--bsdf", xml, "-o", link)
    assert r.exit_code == 2 and "refusing to overwrite an input" in plain_output(r)
    assert xml.read_text() == '<bsdf version="3.0.0" type="diffuse"/>'
