"""Cheap start-up: the command-line modules import neither JAX nor Mitsuba nor usd-core, a
`--help` imports none of them, and a fit does not import Mitsuba or usd-core. (The times are
figures of `benchmarks/bench_startup.py`, not tests.) The choice names the command lines
spell for their help texts are the library's."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
from conftest import ROOT

HEAVY = ("jax", "mitsuba", "pxr", "optimistix", "OpenEXR", "matplotlib")


def _imported(code: str, env: dict | None = None) -> list[str]:
    """The `HEAVY` modules a fresh interpreter has imported after running `code`."""
    probe = (f"{code}\nimport sys, json\n"
             f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         cwd=ROOT, env={**os.environ, **(env or {})}, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _run_app(module: str, args: list[str]) -> str:
    return (f"from {module} import app\ntry:\n    app({args!r})\nexcept SystemExit:\n"
            "    pass\n")


def test_command_modules_and_help_import_nothing_heavy():
    assert _imported("import fitting.cli, renderer.cli, fitting, renderer") == []
    for module, args in (("fitting.cli", ["--help"]), ("fitting.cli", ["fit", "--help"]),
                         ("fitting.cli", ["measure", "--help"]),
                         ("renderer.cli", ["--help"]), ("renderer.cli", ["render", "--help"]),
                         ("renderer.cli", ["compare", "--help"])):
        assert _imported(_run_app(module, args)) == [], args


def test_a_fit_imports_neither_mitsuba_nor_usd(tmp_path):
    from fitting import Samples, plans, save

    plan = plans.uniform(200, seed=1)
    save(Samples(plan.wi, plan.wo, np.full((200, 3), 0.1), plan.weight), tmp_path / "a.npz")
    args = ["fit", str(tmp_path / "a.npz"), "--model", "lambert", "--starts", "1",
            "--no-progress", "-o", str(tmp_path / "f.json")]
    env = {"BRDF_JAX_CACHE": str(ROOT / ".cache" / "jax")}
    assert _imported(_run_app("fitting.cli", args), env) == ["jax"]
    assert json.loads((tmp_path / "f.json").read_text())[0]["model"] == "lambert"


def test_the_choice_names_of_the_help_texts_are_the_librarys():
    from common.exr import AOV_SHAPES
    from fitting import cli as fit_cli
    from fitting.formats import FORMATS
    from fitting.gonio import MODES as MEASURE_MODES
    from fitting.losses import LOSSES
    from fitting.plans import PLANS
    from renderer import cli as scene_cli
    from renderer.integrators.opengl import SHADINGS, VIEWERS
    from renderer.inverse import FIT_MODES, IMAGE_LOSSES
    from renderer.rendering import MODES

    assert fit_cli.PLAN_NAMES == PLANS and fit_cli.LOSS_NAMES == LOSSES
    assert fit_cli.FORMAT_NAMES == FORMATS and fit_cli.MODE_NAMES == MEASURE_MODES
    assert scene_cli.MODE_NAMES == tuple(MODES) and scene_cli.AOV_NAMES == tuple(AOV_SHAPES)
    assert scene_cli.SHADING_NAMES == SHADINGS and scene_cli.VIEWER_NAMES == VIEWERS
    assert scene_cli.FIT_MODE_NAMES == FIT_MODES and scene_cli.IMAGE_LOSS_NAMES == IMAGE_LOSSES


def test_a_command_ends_with_its_status_its_output_and_its_exit_handlers(tmp_path):
    """`common.entry.run` skips the interpreter's teardown but keeps what an exit must do:
    the command's exit status (an int, None as 0, a message as 1), its unflushed output
    and its `atexit` handlers."""
    marker = tmp_path / "handler-ran"
    program = (
        "import atexit, sys, typer\n"
        "from common.entry import run\n"
        "app = typer.Typer()\n"
        "@app.command()\n"
        "def go(code: str):\n"
        f"    atexit.register(lambda: open({str(marker)!r}, 'a').write(code))\n"
        "    sys.stdout.write('partial line, unflushed')\n"
        "    raise SystemExit(None if code == 'none' else int(code) if code.isdigit() else code)\n"
        "run(app)\n")
    for code, status in (("0", 0), ("3", 3), ("none", 0), ("bad input", 1)):
        marker.unlink(missing_ok=True)
        out = subprocess.run([sys.executable, "-c", program, code], capture_output=True,
                             text=True, cwd=ROOT, timeout=120)
        assert out.returncode == status, (code, out.stderr)
        assert out.stdout == "partial line, unflushed"
        assert marker.read_text() == code
        assert ("bad input" in out.stderr) == (code == "bad input")


def test_the_console_commands_run_through_the_fast_exit():
    """`brdf-scene` and `brdf-fit` are `main`, which ends through `common.entry.run`: a usage
    error still exits 2 with click's message, `--help` 0."""
    for module in ("renderer.cli", "fitting.cli"):
        for args, status in ((["--help"], 0), (["no-such-command"], 2)):
            out = subprocess.run([sys.executable, "-c", f"from {module} import main; main()",
                                  *args], capture_output=True, text=True, cwd=ROOT,
                                 timeout=120)
            assert out.returncode == status, (module, args, out.stderr)
            assert ("Usage" in out.stdout + out.stderr)
