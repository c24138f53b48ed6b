"""`common.progress`: a redrawn bar on a terminal, one line per stage (no carriage returns)
elsewhere, and the commands' progress through it."""

from __future__ import annotations

import io

import pytest

from common.progress import progress_bar


class Terminal(io.StringIO):
    def isatty(self):
        return True


def run_stage(stream, **kwargs):
    with progress_bar(total=5, desc="stage", unit="chunks", stream=stream, **kwargs) as bar:
        for _ in range(5):
            bar.update()
        bar.set_postfix(failed=0)


def test_a_terminal_gets_a_redrawn_bar():
    stream = Terminal()
    run_stage(stream)
    out = stream.getvalue()
    assert "\r" in out and "5/5" in out and "stage" in out


def test_a_pipe_gets_one_line_per_stage_with_its_time():
    stream = io.StringIO()
    run_stage(stream)
    out = stream.getvalue()
    assert "\r" not in out
    (line,) = out.splitlines()
    assert line.startswith("stage: 5/5 chunks in ") and line.endswith(" s (failed=0)")
    float(line.split(" in ")[1].split(" s")[0])


def test_labelled_steps_write_one_line_each_when_piped():
    stream = io.StringIO()
    with progress_bar(desc="compare", unit="steps", stream=stream) as bar:
        bar.step("scene: fits")
        bar.step("scene: renders")
    lines = stream.getvalue().splitlines()
    assert len(lines) == 3
    assert lines[0].startswith("compare: scene: fits (") and lines[0].endswith(" s)")
    assert lines[1].startswith("compare: scene: renders (") and lines[1].endswith(" s)")
    assert lines[2].startswith("compare: 2 steps in ")
    assert "\r" not in stream.getvalue()


def test_disabled_writes_nothing_anywhere():
    for stream in (Terminal(), io.StringIO()):
        run_stage(stream, enabled=False)
        assert stream.getvalue() == ""


@pytest.mark.parametrize("mode", ["opengl", "radiosity"])
def test_a_piped_render_command_writes_no_carriage_returns(tmp_path, mode):
    """`brdf-scene render` with its output captured (not a terminal): one line per stage,
    each with its seconds, and no bar updates."""
    from conftest import shared_file
    from typer.testing import CliRunner

    from renderer.cli import app

    scene = shared_file("usd/cornell-box.usda")
    args = ["render", str(scene), "--mode", mode, "--width", "8", "--height", "8", "--spp",
            "2", "-o", str(tmp_path / "out.exr"), "--no-preview"]
    if mode == "radiosity":
        args += ["--patch-size", "2.0"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "\r" not in result.output
    stages = [line for line in result.output.splitlines() if " in " in line
              and line.rstrip().endswith(" s")]
    assert any(line.startswith(f"{mode}: 1/1 chunks in ") for line in stages), result.output
    if mode == "radiosity":
        assert any(line.startswith("radiosity passes: ") for line in stages), result.output


def test_units_report_one_line_per_run_when_piped(capsys):
    """`common.units.Runner(progress=True)` in this process: the run's line, with its
    units done and failed, on the standard error (captured: not a terminal)."""
    from common.units import Runner, Unit

    units = [Unit(str(k), abs, (-k,)) for k in range(3)] + [Unit("bad", int, ("x",))]
    outcomes = Runner(progress=True).run(units, desc="fits")
    assert [o.value for o in outcomes[:3]] == [0, 1, 2] and not outcomes[3].ok
    err = capsys.readouterr().err
    assert "\r" not in err
    (line,) = [line for line in err.splitlines() if line.startswith("fits: ")]
    assert line.startswith("fits: 4/4 units in ") and line.endswith("(running=0, failed=1)")
