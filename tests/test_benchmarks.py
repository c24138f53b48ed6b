"""The benchmarks' infrastructure (`benchmarks/`): the conditions every benchmark records,
interleaved repetitions and their spread, the suite that runs them all and keeps their JSON
per commit, and the docs' figures table, which must be the one the newest results file gives.

No benchmark runs here (they take minutes and time the machine): the suite runs two tiny
stand-in scripts.
"""

from __future__ import annotations

import json
import sys

import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))  # the scripts import their helpers by name

import conditions  # noqa: E402
import report  # noqa: E402
import suite  # noqa: E402


def test_spread_reports_median_min_max_and_flags_a_wide_or_short_one():
    s = conditions.spread([1.0, 1.1, 0.95])
    assert (s["median"], s["min"], s["max"], s["repetitions"]) == (1.0, 0.95, 1.1, 3)
    assert s["spread"] == pytest.approx(0.15) and not s["spread_flagged"]
    assert conditions.spread([1.0, 1.3, 0.9])["spread_flagged"]  # 40 %
    assert conditions.spread([1.0, 1.0])["spread_flagged"]  # fewer than 3 runs
    assert conditions.ratio_spread([2.0, 4.0, 6.0], [1.0, 2.0, 3.0])["values"] == [2.0] * 3
    with pytest.raises(ValueError, match="finite"):
        conditions.spread([1.0, float("nan"), 1.0])


def test_interleaved_alternates_the_sides_after_their_warm_up():
    calls = []
    runs = {"ours": lambda: calls.append("ours") or len(calls),
            "theirs": lambda: calls.append("theirs") or len(calls)}
    out = conditions.interleaved(runs, 3, warmup=True)
    assert calls == ["ours", "theirs"] * 4
    assert out == {"ours": [3, 5, 7], "theirs": [4, 6, 8]}
    with pytest.raises(ValueError, match="at least 3"):
        conditions.interleaved(runs, 2)


@pytest.mark.parametrize("load, warned", [(3.5, True), (0.4, False)])
def test_conditions_record_the_machine_and_warn_on_load(monkeypatch, capsys, load, warned):
    monkeypatch.setattr(conditions.os, "getloadavg", lambda: (load, 2.0, 1.0))
    run = conditions.Conditions.start()
    record = run.record({"ratio": conditions.spread([1.0, 2.0, 1.5])})
    err = capsys.readouterr().err
    assert record["load_average_before"] == [load, 2.0, 1.0]
    assert record["loaded"] is warned and ("load average 3.50" in err) is warned
    assert any("load average" in w for w in record["warnings"]) is warned
    assert any(w.startswith("/ratio: spread 67%") for w in record["warnings"]), record
    assert record["cpus"] >= 1 and record["cpu_model"]
    assert set(record["versions"]) == {"jax", "jaxlib", "mitsuba", "drjit", "embree"}
    assert record["versions"]["jax"]  # installed in the project's environment
    commit = record["git"]["commit"]
    assert commit is None or len(commit) == 40


def _script(folder, name, body):
    path = folder / name
    path.write_text(body)
    return str(path)


def test_suite_runs_every_entry_goes_on_after_a_failure_and_writes_one_file(tmp_path,
                                                                           monkeypatch):
    good = _script(tmp_path, "good.py", "import json, sys\n"
                   "print(json.dumps({'quick': '--quick' in sys.argv, 'value': 2.0}))\n")
    bad = _script(tmp_path, "bad.py", "raise SystemExit('no Mitsuba here')\n")
    noise = _script(tmp_path, "noise.py", "print('not json')\n")
    entries = (suite.Entry("bad", bad), suite.Entry("good", good), suite.Entry("noise", noise))
    monkeypatch.setattr(suite, "SUITE", entries)
    monkeypatch.setattr(suite, "RESULTS", tmp_path / "results")
    seen = []  # the file as each benchmark starts: the ones before it are already written
    run_entry = suite.run_entry

    def recording(entry, quick, timeout_s):
        target = suite.results_path(conditions.git_commit()["commit"])
        seen.append(list(json.loads(target.read_text())["benchmarks"]) if target.is_file()
                    else None)
        return run_entry(entry, quick, timeout_s)

    monkeypatch.setattr(suite, "run_entry", recording)
    path, data = suite.run_suite(entries, quick=True, timeout_s=60, merge=False)
    assert seen == [None, ["bad"], ["bad", "good"]]
    assert data["finished_utc"] is not None
    assert path.parent == tmp_path / "results" and path.suffix == ".json"
    written = json.loads(path.read_text())
    assert written == data and list(written["benchmarks"]) == ["bad", "good", "noise"]
    assert written["quick"] is True and written["load_average_before"]
    assert not written["benchmarks"]["bad"]["ok"]
    assert "no Mitsuba here" in written["benchmarks"]["bad"]["error"]
    assert written["benchmarks"]["good"]["ok"]
    assert written["benchmarks"]["good"]["result"] == {"quick": True, "value": 2.0}
    assert "not one JSON object" in written["benchmarks"]["noise"]["error"]
    # --only: one entry again, the others kept
    _, again = suite.run_suite(entries[1:2], quick=True, timeout_s=60, merge=True)
    assert list(again["benchmarks"]) == ["bad", "good", "noise"]
    assert again["started_utc"] == written["started_utc"]
    with pytest.raises(SystemExit, match="quick"):
        suite.run_suite(entries[1:2], quick=False, timeout_s=60, merge=True)


def test_settle_waits_for_the_load_to_fall_and_no_longer_than_allowed():
    """The suite's wait before a benchmark: until the 1-minute load is at most 1, polling,
    and never past its limit."""
    clock = [0.0]

    def sleep(s):
        clock[0] += s

    def falling():  # 2.0 at the start, 1 after 40 s
        return [2.0 - clock[0] / 40, 0.0, 0.0]

    assert suite.settle(90, load=falling, sleep=sleep, clock=lambda: clock[0]) == 40.0
    clock[0] = 0.0
    assert suite.settle(90, load=lambda: [3.0], sleep=sleep, clock=lambda: clock[0]) == 90.0
    clock[0] = 0.0
    assert suite.settle(90, load=lambda: [0.2], sleep=sleep, clock=lambda: clock[0]) == 0.0


def _results(tmp_path, name, started, benchmarks, quick=True):
    data = {"commit": name * 12, "dirty": False, "quick": quick, "started_utc": started,
            "finished_utc": started, "load_average_before": [0.5, 0.5, 0.5],
            "load_average_after": [0.6, 0.5, 0.5], "benchmarks": benchmarks}
    path = tmp_path / f"{name * 12}.json"
    path.write_text(json.dumps(data))
    return path


def _ok(result, load=0.3):
    return {"script": "x.py", "argv": [], "ok": True, "seconds": 1.0,
            "result": {**result, "conditions": {"load_average_before": [load, 0, 0],
                                                "load_limit": 1.0, "cpus": 2,
                                                "cpu_model": "test CPU"}}}


def test_report_formats_spread_load_targets_and_failures(tmp_path):
    ratio = conditions.spread([1.5, 1.9, 2.4])
    _results(tmp_path, "a", "2026-01-01T00:00:00+00:00", {})
    newest = _results(tmp_path, "b", "2026-02-01T00:00:00+00:00", {
        "path": _ok({"quick": True, "equal_error_time_ratio": {"ratio": ratio}}, load=4.0),
        "fit": _ok({"quick": True, "one_fit": {"speedup_excluding_compile":
                                               conditions.spread([6.0, 6.1, 6.2])},
                    "batch": {"speedup_including_compile": conditions.spread([3, 3, 3])}}),
        "inverse": {"script": "bench_inverse.py", "argv": [], "ok": False, "seconds": 70.0,
                    "error": "exit status 1: ValueError: parameter out of domain"}})
    assert report.newest(tmp_path) == newest
    text = report.table(newest)
    rows = {line.split("|")[3].strip(): line for line in text.splitlines()
            if line.startswith("| `")}
    path_row = rows["`/equal_error_time_ratio/ratio`"]
    assert "1.9 (1.5–2.4, 3 runs) **spread 47%**" in path_row and "4.00 **loaded**" in path_row
    assert "| met |" in path_row  # median 1.9 <= 2
    assert "| met |" in rows["`/one_fit/speedup_excluding_compile`"]
    assert "not compared (quick form)" in rows["`/batch/speedup_including_compile`"]
    assert "**failed**: exit status 1" in rows["`/time_to_accuracy_ratio_ours_over_mitsuba`"]
    assert "not run" in rows["`/agreement`"]
    doc = f"intro\n{report.BEGIN}\nold table\n{report.END}\noutro\n"
    replaced = report.replace_block(doc, text)
    assert replaced.startswith("intro\n") and replaced.endswith("\noutro\n")
    assert "old table" not in replaced
    with pytest.raises(ValueError, match="no generated-figures block"):
        report.replace_block("no markers", text)


def test_report_plots_every_figure_over_the_results_files(tmp_path):
    for k, name in enumerate("ab"):
        _results(tmp_path, name, f"2026-0{k + 1}-01T00:00:00+00:00", {
            "brdf": _ok({"ratio": conditions.spread([0.1 + k, 0.2 + k, 0.3 + k])})})
    out = report.plot_history(tmp_path, tmp_path / "history.png")
    assert out.stat().st_size > 0


def test_docs_figures_are_the_newest_results_files():
    """The "Latest figures" table of `docs/benchmarks.md` is exactly what
    `benchmarks/report.py` writes from the newest file of `benchmarks/results/`."""
    docs = report.DOCS.read_text()
    newest = report.newest()
    assert report.replace_block(docs, report.table(newest)) == docs, (
        f"docs/benchmarks.md does not show {newest.name}: run python benchmarks/report.py")
