"""`brdf-scene render` and `brdf-scene info` through typer's CliRunner."""

from __future__ import annotations

import pytest
from conftest import plain_output, says, shared_file
from typer.testing import CliRunner

from common.exr import read_exr
from renderer.cli import app

runner = CliRunner()


def test_info_lists_what_was_loaded_and_what_was_not():
    path = shared_file("usd/luxtest-sphere.usda")
    r = runner.invoke(app, ["info", str(path), "--time", "51"])
    assert r.exit_code == 0, r.output
    for text in ("324 triangles", "sphere: /lights/sphere_light", "camera: /cameras/camera1",
                 "/materials/usdpreviewsurface1: UsdPreviewSurface -> Lambertian",
                 "not supported: 1", "IES light profiles are not supported"):
        assert text in r.output, (text, r.output)


def test_render_writes_the_exr_with_aovs_the_preview_and_a_summary(tmp_path):
    path = shared_file("usd/luxtest-rect.usda")
    out = tmp_path / "rect.exr"
    r = runner.invoke(app, ["render", str(path), "--mode", "direct", "--shadows", "--spp", "4",
                            "--width", "16", "--height", "12", "--time", "10", "--seed", "3",
                            "--aov", "depth", "--aov", "albedo", "-o", str(out),
                            "--no-progress"])
    assert r.exit_code == 0, r.output
    summary = r.output.splitlines()[0]
    for text in ("324 triangles", "lights: 1 rect", "2 materials", "compile", "render"):
        assert text in summary, (text, summary)
    image, aovs, _ = read_exr(out)
    assert image.shape == (12, 16, 3) and image.mean() > 0
    assert set(aovs) == {"depth", "albedo"}
    depth = aovs["depth"]  # the floor is 30 m below the camera; the corners see nothing
    assert abs(depth.max() - 30.0) < 1e-3 and depth.min() == 0.0
    assert (tmp_path / "rect.png").is_file()


def test_render_with_reference_and_the_opengl_mode(tmp_path):
    path = shared_file("usd/luxtest-disk.usda")
    out = tmp_path / "disk.exr"
    r = runner.invoke(app, ["render", str(path), "--mode", "opengl", "--shading", "gouraud",
                            "--spp", "2", "--width", "8", "--height", "8", "-o", str(out),
                            "--no-preview", "--reference", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "Mitsuba direct" in r.output and "relative MSE" in r.output
    assert (tmp_path / "disk.mitsuba.exr").is_file()
    assert not (tmp_path / "disk.png").exists()


def test_errors_name_the_problem(tmp_path):
    missing = tmp_path / "nowhere.usda"
    r = runner.invoke(app, ["render", str(missing), "-o", str(tmp_path / "x.exr")])
    assert r.exit_code == 1 and str(missing) in r.output
    path = shared_file("usd/luxtest-disk.usda")
    r = runner.invoke(app, ["render", str(path), "--mode", "raytrace", "-o", str(tmp_path / "x.exr")])
    assert r.exit_code == 2 and "raytrace" in r.output
    r = runner.invoke(app, ["info", str(path), "--camera", "/nope"])
    assert r.exit_code == 1 and "/nope" in r.output
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("output, message", [
    ("scene", "refusing to overwrite an input"),
    ("x.png", "-o x.png and PNG preview x.png are the same file"),
    ("nowhere/x.exr", "directory nowhere does not exist"),
    (".", "is a directory"),
])
def test_outputs_never_destroy_inputs_and_are_checked_first(tmp_path, monkeypatch, output,
                                                            message):
    scene = tmp_path / "s.usda"
    scene.write_bytes(shared_file("usd/luxtest-disk.usda").read_bytes())
    monkeypatch.chdir(tmp_path)
    out = str(scene) if output == "scene" else output
    r = runner.invoke(app, ["render", str(scene), "-o", out, "--no-progress"])
    assert r.exit_code == 2, r.output
    assert message in plain_output(r)
    assert scene.read_bytes() == shared_file("usd/luxtest-disk.usda").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.usda"]


def test_reference_output_may_not_be_the_scene(tmp_path):
    scene = tmp_path / "s.mitsuba.exr"  # an odd name, but the reference would overwrite it
    scene.write_bytes(shared_file("usd/luxtest-disk.usda").read_bytes())
    r = runner.invoke(app, ["render", str(scene), "-o", str(tmp_path / "s.exr"),
                            "--reference", "--no-progress"])
    assert r.exit_code == 2 and "Mitsuba reference" in plain_output(r)


@pytest.mark.parametrize("args", [
    ["--time", "nan"], ["--exposure", "nan"], ["--exposure", "inf"], ["--spp", "0"],
    ["--width", "0"], ["--patch-size", "0"], ["--patch-size", "nan"], ["--max-depth", "0"],
    ["--rr-depth", "0"], ["--max-memory", "-1G"],
])
def test_render_option_values_are_checked_at_parse_time(tmp_path, args):
    path = shared_file("usd/luxtest-disk.usda")
    r = runner.invoke(app, ["render", str(path), "-o", str(tmp_path / "x.exr"), *args])
    assert r.exit_code == 2, r.output
    assert args[0] in plain_output(r)
    assert ("not a memory size" if args[0] == "--max-memory" else "Invalid value") in plain_output(r)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("args, message", [
    (["--max-depth", "3"], "max_depth = 3 applies to mode path and radiosity; mode direct"),
    (["--mode", "path", "--shadows"], "shadows = True applies to mode direct; mode path"),
    (["--mode", "opengl", "--patch-size", "1"], "patch_size = 1.0 applies to mode radiosity"),
])
def test_an_option_of_another_mode_is_refused(tmp_path, args, message):
    """No option is ignored in silence (`renderer.rendering.MODE_FIELDS`)."""
    path = shared_file("usd/luxtest-disk.usda")
    r = runner.invoke(app, ["render", str(path), "-o", str(tmp_path / "x.exr"), *args])
    assert r.exit_code == 2, r.output
    assert message in " ".join(plain_output(r).split())
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("args", [["--samples", "0"], ["--width", "0"], ["--spp", "0"],
                                  ["--tolerance", "nan"], ["--reference-spp", "0"]])
def test_compare_option_values_are_checked_at_parse_time(tmp_path, args):
    path = shared_file("usd/luxtest-disk.usda")
    r = runner.invoke(app, ["compare", str(path), "-o", str(tmp_path / "out"), *args])
    assert r.exit_code == 2, r.output
    assert args[0] in plain_output(r)
    assert not list(tmp_path.iterdir())


def test_compare_refuses_an_output_that_is_a_file(tmp_path):
    out = tmp_path / "out"
    out.write_text("not a directory")
    r = runner.invoke(app, ["compare", str(shared_file("usd/luxtest-disk.usda")), "-o", str(out)])
    assert r.exit_code == 2 and "exists and is not a directory" in plain_output(r)


@pytest.mark.parametrize("args, message", [
    (["--width", "100000", "--height", "100000"], "rendering 100000 x 100000 pixels"),
    (["--mode", "radiosity", "--patch-size", "0.001"], "radiosity patches needs about"),
    (["--max-memory", "1M"], "more than the limit set by --max-memory"),
])
def test_render_sizes_are_checked_before_allocating(tmp_path, args, message):
    """(A limit of 64 GiB unless the case sets one: the outcome does not depend on the
    machine's memory.)"""
    path = shared_file("usd/luxtest-disk.usda")
    limit = [] if "--max-memory" in args else ["--max-memory", "64G"]
    r = runner.invoke(app, ["render", str(path), "-o", str(tmp_path / "x.exr"), *args,
                            *limit, "--no-progress"])
    assert r.exit_code == 1, r.output
    assert message in plain_output(r) and "needs about" in plain_output(r)
    assert not list(tmp_path.iterdir())


def test_scenes_of_one_file_name_get_folders_of_their_own():
    from renderer.compare.pipeline import scene_folders

    assert scene_folders(["x/glossy.usda", "y/matte.usda"]) == ["glossy", "matte"]
    assert scene_folders(["a/duo.usda", "b/duo.usda"]) == ["a-duo", "b-duo"]
    assert scene_folders(["s/a/duo.usda", "t/a/duo.usda", "duo2.usda"]) == [
        "s-a-duo", "t-a-duo", "duo2"]
    assert scene_folders(["duo.usda", "duo.usda"]) == ["duo", "duo-2"]


def test_compare_keeps_scenes_of_one_file_name_apart_and_prints_no_traceback(tmp_path):
    """`compare a/duo.usda b/duo.usda`: each scene writes into a folder of its own, and the
    command says which; a scene that cannot be loaded is one failed item (exit 1, its path
    named), reported without a Python traceback."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    out = tmp_path / "out"
    r = runner.invoke(app, ["compare", str(tmp_path / "a" / "duo.usda"),
                            str(tmp_path / "b" / "duo.usda"), "-o", str(out)])
    assert r.exit_code == 1
    assert says(r, f"this one's files go to {out / 'a-duo'}",
                f"this one's files go to {out / 'b-duo'}",
                f"failed: {tmp_path / 'a' / 'duo.usda'}: StageError")
    assert "Traceback" not in r.output
    assert {p.name for p in out.iterdir()} >= {"a-duo", "b-duo", "report.html", "results.json"}
