"""Hostile input across the commands: every file a command writes, derived names included
(`<stem>.fitted.exr`, a PNG preview, the files of a `--report` directory, a light's EXR, a
scene's output folder), is checked against every input before any work
(`common.outputs.check_outputs`), so that no derived output resolves to an input, whether
through the same name, a symbolic link, a linked directory or a hard link; and text from the
user's files is escaped in the Markdown reports (`common.markdown`).

Each case links the derived output to an input, runs the command, and asserts a usage error
(exit 2) naming the output, and that the input did not change.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from conftest import ROOT, digests, says
from typer.testing import CliRunner

from common.markdown import escape
from common.outputs import OutputPathError, check_outputs

SCENE = ROOT / "scenes" / "sphere-trio.usda"
CLAY = "/World/Looks/Clay"
FIT_IMAGE = ["fit-image", "--material", CLAY, "--model", "lambert", "--no-progress"]

CASES = {
    # name: (program, arguments with {tmp}, the derived output, the input it is linked to,
    #        what the refusal names)
    "render preview": ("scene", ["render", "{tmp}/s.usda", "-o", "{tmp}/x.exr"],
                       "x.png", "s.usda", "PNG preview"),
    "render reference": ("scene", ["render", "{tmp}/s.usda", "-o", "{tmp}/x.exr", "--reference"],
                         "x.mitsuba.exr", "s.usda", "Mitsuba reference"),
    "fit-image fitted": ("scene", [*FIT_IMAGE, "{tmp}/s.usda", "--target", "{tmp}/t.exr", "-o",
                                   "{tmp}/fits.json"], "fits.fitted.exr", "t.exr",
                         "--output (fitted render)"),
    "fit-image difference": ("scene", [*FIT_IMAGE, "{tmp}/s.usda", "--target", "{tmp}/t.exr",
                                       "--mask", "{tmp}/m.png", "-o", "{tmp}/fits.json"],
                             "fits.difference.exr", "m.png", "--output (difference)"),
    "fit-image report": ("scene", [*FIT_IMAGE, "{tmp}/s.usda", "--target", "{tmp}/t.exr", "-o",
                                   "{tmp}/fits.json", "--report", "{tmp}/r"], "r/target.exr",
                         "t.exr", "--report (target.exr)"),
    "fit-image usd": ("scene", [*FIT_IMAGE, "{tmp}/s.usda", "--target", "mitsuba", "-o",
                                "{tmp}/fits.json", "--usd", "{tmp}/fitted.usda"],
                      "fitted.usda", "s.usda", "--usd"),
    "compare report": ("scene", ["compare", "{tmp}/s.usda", "-o", "{tmp}/out"],
                       "out/report.html", "s.usda", "--output (report.html)"),
    "compare results": ("scene", ["compare", "{tmp}/s.usda", "-o", "{tmp}/out"],
                        "out/results.json", "s.usda", "--output (results.json)"),
    "measure light image": ("fit", ["measure", "--bsdf", "{tmp}/bsdf.xml", "--mode", "image",
                                    "--lights", "2", "-o", "{tmp}/m.npz"],
                            "m_light01.exr", "bsdf.xml", "--output (image of light 1)"),
    "inspect plot": ("fit", ["inspect", "{tmp}/in.npz", "--plot", "{tmp}/p.png"],
                     "p.png", "in.npz", "--plot"),
    "convert target": ("fit", ["convert", "{tmp}/in.npz", "{tmp}/out.csv"],
                       "out.csv", "in.npz", "TARGET"),
    "fit report page": ("fit", ["fit", "{tmp}/in.npz", "--report", "{tmp}/rep"],
                        "rep/report.md", "in.npz", "--report (report.md)"),
    "fit lobe plot": ("fit", ["fit", "{tmp}/in.npz", "--report", "{tmp}/rep"],
                      "rep/lobes_00_in.png", "in.npz", "--report (lobes_00_in.png)"),
}
INPUTS = ("s.usda", "t.exr", "m.png", "bsdf.xml", "in.npz")


def _app(program: str):
    if program == "scene":
        from renderer.cli import app
    else:
        from fitting.cli import app
    return app


def _link(kind: str, output: Path, source: Path) -> None:
    """Make `output` the file `source` by `kind`: a symbolic link, a hard link, or (for an
    output inside a folder) a symbolic link of that folder to the input's."""
    if kind == "linked folder":
        output.parent.symlink_to(source.parent, target_is_directory=True)
        os.rename(source, source.with_name(output.name))
        return
    output.parent.mkdir(parents=True, exist_ok=True)
    if kind == "symlink":
        output.symlink_to(source)
    else:
        os.link(source, output)


LINKS = [(case, kind) for case in CASES for kind in ("symlink", "hard link", "linked folder")
         if kind != "linked folder" or "/" in CASES[case][2]]
"""Every case by every kind of link; a folder link only for outputs in a folder of their own."""


@pytest.mark.parametrize("case, kind", LINKS)
def test_no_derived_output_resolves_to_an_input(tmp_path, case, kind):
    program, args, output, source, named = CASES[case]
    inputs = tmp_path / "in"
    inputs.mkdir()
    for name in INPUTS:
        (inputs / name).write_text(f"an input: {name}\n")
    work = tmp_path / "work"
    work.mkdir()
    for name in INPUTS:  # the inputs as the command names them
        (work / name).symlink_to(inputs / name)
    source_path = inputs / source
    _link(kind, work / output, source_path)
    if kind == "linked folder":  # the input now lives in the folder the output goes to
        (work / source).unlink()
        (work / source).symlink_to(source_path.with_name(Path(output).name))
    before = digests([inputs])
    r = CliRunner().invoke(_app(program), [a.format(tmp=work) for a in args])
    assert r.exit_code == 2, r.output
    assert says(r, named, "is the input") or says(r, named, "is inside it"), r.output
    assert digests([inputs]) == before


def test_an_owned_folder_may_not_hold_an_input(tmp_path):
    """A directory the command fills with names of its own choosing (a cache, a scene's
    folder of renders) may not hold an input, whatever it is named."""
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache" / "in.npz").write_text("input")
    with pytest.raises(OutputPathError, match="--cache .*cache would hold the command's own "
                                              "files, and the input .*in.npz is inside it"):
        check_outputs({}, [tmp_path / "cache" / "in.npz"], owned={"--cache": tmp_path / "cache"})
    check_outputs({"--report (a.png)": tmp_path / "new" / "a.png"}, [tmp_path / "in.npz"],
                  directories={"--report": tmp_path / "new"})  # created by the command
    with pytest.raises(OutputPathError, match="directory .*missing does not exist"):
        check_outputs({"-o": tmp_path / "missing" / "a.json"})


@pytest.mark.parametrize("text, shown", [
    ('"><img src=x onerror=alert(1)>.csv', "&quot;&gt;&lt;img src=x onerror=alert\\(1\\)&gt;.csv"),
    ("a|b", "a\\|b"),
    ("[link](http://x)", "\\[link\\]\\(http://x\\)"),
    ("**bold** _em_ `code`", "\\*\\*bold\\*\\* \\_em\\_ \\`code\\`"),
    ("two\nlines", "two lines"),
    ("/World/Looks/Clay", "/World/Looks/Clay"),
])
def test_markdown_escape_leaves_no_markup(text, shown):
    assert escape(text) == shown


def test_the_image_fit_report_escapes_what_came_from_files():
    """`fit-image --report`: the target's path, material and light prim paths and notes go
    into `report.md` as text, never as HTML."""
    from renderer.inverse.report import report_markdown

    hostile = '"><img src=x onerror=alert(1)>'
    data = {"target": f"{hostile}.exr", "size": [4, 4], "pixels": 16,
            "options": {"mode": "path", "spp": 1, "seed": 0, "max_depth": 3, "loss": "rel"},
            "solve": {"steps": 1, "status": "successful", "compile_s": 0.0, "run_s": 0.0},
            "losses": {"rel": 0.1},
            "check": {"batches": 4, "spp": 4, "losses": {"rel": 0.1},
                      "error": {"value": 0.1, "lower": 0.05, "upper": 0.2, "confidence": 0.95}},
            "fits": {f"/World/{hostile}": {"model": "lambert", "params": {"albedo": [0.5]},
                                           "uncertainty": {}, "flags": [hostile]}},
            "lights": {f"/World/{hostile}": {"scale": 1.0, "uncertainty": 0.1}},
            "comparison": [{"material": hostile, "params": {}, "times": {}, "errors": {},
                            "notes": [hostile]}]}
    page = report_markdown(data, ["target.png"])
    assert "<img" not in page and page.count("&lt;img src=x onerror=alert\\(1\\)&gt;") == 6


def test_no_output_overwrites_a_file_the_stage_is_made_of(tmp_path):
    """A stage's inputs are its layers and the assets they name as well as its root file
    (`renderer.usd.stage_files`): `render -o tex.exr` would write its PNG preview over the
    stage's texture `tex.png`, `fit-image --usd base.usda` the fitted layer over its
    sublayer; both are refused (exit 2), and no file of the stage changes."""
    from PIL import Image

    from renderer.cli import app

    (tmp_path / "base.usda").write_text("#usda 1.0\n")
    Image.new("RGB", (2, 2), (200, 30, 30)).save(tmp_path / "tex.png")
    stage = tmp_path / "s.usda"
    stage.write_text('#usda 1.0\n(\n    subLayers = [@./base.usda@]\n)\n\ndef Shader "Image"\n{\n'
                     '    uniform token info:id = "UsdUVTexture"\n'
                     '    asset inputs:file = @./tex.png@\n}\n')
    before = digests([tmp_path])
    r = CliRunner().invoke(app, ["render", str(stage), "-o", str(tmp_path / "tex.exr")])
    assert r.exit_code == 2 and says(r, f"PNG preview {tmp_path / 'tex.png'} is the input")
    r = CliRunner().invoke(app, [*FIT_IMAGE, str(stage), "--target", "mitsuba", "-o",
                                 str(tmp_path / "fits.json"), "--usd", str(tmp_path / "base.usda")])
    assert r.exit_code == 2 and says(r, f"--usd {tmp_path / 'base.usda'} is the input")
    assert digests([tmp_path]) == before
