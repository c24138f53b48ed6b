"""Run every benchmark in sequence and keep their JSON in `benchmarks/results/<commit>.json`.

`./run.sh bench [--quick] [--only NAME ...]` calls this module. Each entry of `SUITE` runs as
its own process (`python benchmarks/<script> [args] [--quick]`: a fresh interpreter, so one
benchmark's compiled kernels and threads do not carry into the next), one after the other so
that no two compete for the CPUs, each once the load that the one before left has settled
(`settle`, up to `--settle` seconds). Its standard output must be one JSON object
(`conditions.Conditions.emit`); its standard error goes to the terminal.

A benchmark that fails (non-zero exit, no JSON, past `--timeout`) is recorded with its exit
status and the tail of its error output, and the suite goes on; the command exits 1 when any
failed. The results file is rewritten after each benchmark, atomically
(`common.atomic.atomic_path`), so that an interrupted suite keeps the benchmarks it
finished: `{"commit", "dirty", "quick", "started_utc", "finished_utc" (null until the last
benchmark is done), "load_average_before", "load_average_after", "benchmarks": {name:
{"script", "argv", "ok", "seconds", "settled_s", "result" | "error"}}}` (`settled_s`: the
seconds waited for the load to settle before it, `settle`). With `--only`, the named
benchmarks replace theirs in the file of the same commit and the others are kept (with the
suite's first start and load), so that a suite can be run one benchmark at a time.

The file is named by the commit checked out (12 hex digits); `dirty` says that tracked files
differed from it. `benchmarks/report.py` turns the newest file into the table of
`docs/benchmarks.md`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

from conditions import LOAD_LIMIT, RESULTS, ROOT, git_commit, load_average, now_utc

from common.atomic import atomic_path


@dataclasses.dataclass(frozen=True)
class Entry:
    """One benchmark of the suite: its name in the results, its script and arguments."""

    name: str
    script: str
    args: tuple[str, ...] = ()
    full_args: tuple[str, ...] = ()
    """Arguments of the full form only (outputs that the docs show, such as a plot)."""

    def argv(self, quick: bool) -> list[str]:
        return [sys.executable, str(ROOT / "benchmarks" / self.script), *self.args,
                *(["--quick"] if quick else self.full_args)]


SUITE = (
    Entry("gonio", "bench_gonio.py"),
    Entry("brdf", "bench_brdf.py"),
    Entry("fit", "bench_fit.py"),
    Entry("startup", "bench_startup.py"),
    Entry("measured", "bench_measured.py"),
    Entry("raycast", "bench_raycast.py"),
    Entry("path", "bench_path.py",
          full_args=("--plot", str(ROOT / "docs" / "images" / "bench_path.png"))),
    Entry("path_large", "bench_path.py", ("--large",)),
    Entry("inverse", "bench_inverse.py"),
    Entry("batch", "bench_batch.py"),
    Entry("select", "bench_select.py"),
    Entry("radiosity", "bench_radiosity.py"),
)


def run_entry(entry: Entry, quick: bool, timeout_s: float) -> dict:
    """Run one benchmark; its record for the results file (never raises for its failure)."""
    argv = entry.argv(quick)
    print(f"[bench] {entry.name}: {' '.join(argv[1:])}", file=sys.stderr, flush=True)
    start = time.perf_counter()
    record = {"script": entry.script, "argv": argv[2:], "ok": False}
    try:
        proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True,
                              timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        record["seconds"] = round(time.perf_counter() - start, 1)
        tail = (exc.stderr or b"")[-2000:]
        record["error"] = (f"timed out after {timeout_s:g} s: "
                           f"{tail.decode(errors='replace') if isinstance(tail, bytes) else tail}")
        return record
    record["seconds"] = round(time.perf_counter() - start, 1)
    sys.stderr.write(proc.stderr)
    if proc.returncode != 0:
        record["error"] = f"exit status {proc.returncode}: {proc.stderr[-2000:]}"
        return record
    try:
        record["result"] = json.loads(proc.stdout)
    except json.JSONDecodeError as exc:
        record["error"] = f"standard output is not one JSON object ({exc}): {proc.stdout[-500:]}"
        return record
    record["ok"] = True
    return record


def settle(max_wait_s: float, *, load=load_average, sleep=time.sleep,
           clock=time.monotonic, poll_s: float = 5.0) -> float:
    """Wait until the 1-minute load average is at most `LOAD_LIMIT` (1), or `max_wait_s` have
    passed; the
    seconds waited. The benchmark before keeps both CPUs busy, and its load decays with the
    average's one-minute time constant (from 2 to 1 in about 42 s): without the wait every
    benchmark after the first would start on a machine its own suite loaded."""
    start = clock()
    while load()[0] > LOAD_LIMIT and clock() - start < max_wait_s:
        sleep(poll_s)
    return round(clock() - start, 1)


def results_path(commit: str | None) -> Path:
    return RESULTS / f"{(commit or 'uncommitted')[:12]}.json"



def run_suite(entries, quick: bool, timeout_s: float, merge: bool,
              settle_s: float = 0.0) -> tuple[Path, dict]:
    """Run `entries` in order, each after up to `settle_s` seconds for the load to settle
    (`settle`), and write the results file (module docstring)."""
    git = git_commit()
    path = results_path(git["commit"])
    previous = json.loads(path.read_text()) if merge and path.is_file() else {}
    data = {"commit": git["commit"], "dirty": git["dirty"], "quick": quick,
            "started_utc": previous.get("started_utc", now_utc()),
            "load_average_before": previous.get("load_average_before", load_average()),
            "benchmarks": dict(previous.get("benchmarks", {}))}
    if previous and previous.get("quick") != quick:
        raise SystemExit(f"{path} holds {'quick' if previous.get('quick') else 'full'} runs; "
                         f"run --only with the same --quick setting, or without --only")
    data["finished_utc"] = None
    for entry in entries:
        waited = settle(settle_s)
        data["benchmarks"][entry.name] = run_entry(entry, quick, timeout_s)
        data["benchmarks"][entry.name]["settled_s"] = waited
        status = "ok" if data["benchmarks"][entry.name]["ok"] else "FAILED"
        print(f"[bench] {entry.name}: {status} in {data['benchmarks'][entry.name]['seconds']} s",
              file=sys.stderr, flush=True)
        write_results(path, data)
    data["finished_utc"] = now_utc()
    write_results(path, data)
    return path, data


def write_results(path: Path, data: dict) -> None:
    """Write `data` at `path` atomically, its benchmarks in `SUITE` order, with the load
    average now."""
    data["load_average_after"] = load_average()
    data["benchmarks"] = {e.name: data["benchmarks"][e.name] for e in SUITE
                          if e.name in data["benchmarks"]}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="each benchmark's --quick form")
    parser.add_argument("--only", nargs="+", choices=[e.name for e in SUITE], default=None,
                        help="run these only, replacing theirs in this commit's file")
    parser.add_argument("--timeout", type=float, default=3600.0,
                        help="seconds allowed per benchmark")
    parser.add_argument("--settle", type=float, default=60.0,
                        help="most seconds to wait before each benchmark for the 1-minute "
                             "load average to fall to 1")
    args = parser.parse_args(argv)
    entries = [e for e in SUITE if args.only is None or e.name in args.only]
    path, data = run_suite(entries, args.quick, args.timeout, merge=args.only is not None,
                           settle_s=args.settle)
    failed = [name for name, r in data["benchmarks"].items() if not r["ok"]]
    print(f"[bench] wrote {path}" + (f"; failed: {', '.join(failed)}" if failed else ""),
          file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
