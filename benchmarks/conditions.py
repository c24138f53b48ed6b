"""What every benchmark records beside its figures, and how it repeats the ones it compares.

A timing is only as good as the machine it ran on: on a shared machine another process can
slow one side of a comparison more than the other (the two sides use their threads
differently). So every script in `benchmarks/`:

1. calls `Conditions.start()` first, which reads the load average and warns on stderr when
   its 1-minute figure exceeds `LOAD_LIMIT` (1: more than half of the project's 2 cores
   busy before the benchmark starts);
2. times each compared pair with `interleaved` (ours, theirs, ours, theirs, ...: both sides
   see the same machine), at least `REPEATS` times, and reports the ratio with `spread`:
   median, min and max, and a flag when the spread `(max - min) / median` exceeds
   `SPREAD_LIMIT` (20 %);
3. prints its JSON object through `Conditions.emit`, which adds a `conditions` object: load
   average before and after (1, 5 and 15 minutes), CPU count and model, the versions of JAX,
   jaxlib, Mitsuba, Dr.Jit and Embree (the `embreex` wheel that ships its library), the git
   commit (and whether the working tree had changes), the wall seconds, and `warnings`: the
   load warning and one line per flagged spread, so that a reader of the file sees them
   without reading every figure.

The versions are read from the installed packages' metadata (`importlib.metadata`), so that
recording them imports nothing (`bench_startup.py` times imports; `bench_batch.py`'s
workers must not import JAX first).
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LOAD_LIMIT = 1.0
"""A 1-minute load average above this before a run makes its figures suspect."""
RESULTS = ROOT / "benchmarks" / "results"
"""Where the suite writes one results file per commit (`suite.py`, `report.py`)."""


def now_utc() -> str:
    """The time now, UTC, ISO 8601 to the second."""
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
SPREAD_LIMIT = 0.2
"""A repeated figure whose `(max - min) / median` exceeds this is flagged."""
REPEATS = 3
"""The fewest repetitions of a compared pair."""
PACKAGES = {"jax": "jax", "jaxlib": "jaxlib", "mitsuba": "mitsuba", "drjit": "drjit",
            "embree": "embreex"}
"""The versions recorded: name in the JSON -> distribution name."""


def load_average() -> list[float]:
    """The 1-, 5- and 15-minute load averages, rounded to 0.01."""
    return [round(x, 2) for x in os.getloadavg()]


def cpu_model() -> str:
    """The CPU's model name (`/proc/cpuinfo`), else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_count() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def versions() -> dict[str, str | None]:
    """The installed version of each of `PACKAGES` (None where it is not installed)."""
    out = {}
    for name, dist in PACKAGES.items():
        try:
            out[name] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_commit(root: Path = ROOT) -> dict[str, Any]:
    """`{"commit": full hash or None, "dirty": bool}` of the repository at `root` (dirty:
    tracked files differ from the commit, so the figures may not be the commit's)."""
    def git(*args):
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                              text=True, timeout=30)

    try:
        head = git("rev-parse", "HEAD")
        status = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": False}
    if head.returncode != 0:
        return {"commit": None, "dirty": False}
    return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip())}


def spread(values: Sequence[float], limit: float = SPREAD_LIMIT) -> dict[str, Any]:
    """The median of repeated figures with their min, max and spread `(max - min) /
    median`; `spread_flagged` when the spread exceeds `limit` or there are fewer than
    `REPEATS` values (too few to know the spread)."""
    v = np.asarray([float(x) for x in values], np.float64)
    if v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"spread of {list(values)!r}: needs finite values")
    median = float(np.median(v))
    width = float((v.max() - v.min()) / abs(median)) if median else float("inf")
    return {"median": median, "min": float(v.min()), "max": float(v.max()),
            "spread": width, "repetitions": int(v.size), "values": v.tolist(),
            "spread_flagged": bool(width > limit or v.size < REPEATS)}


def ratio_spread(numerators: Sequence[float], denominators: Sequence[float]) -> dict[str, Any]:
    """`spread` of the per-repetition ratios `numerators[k] / denominators[k]` (a pair of
    each repetition of `interleaved`)."""
    if len(numerators) != len(denominators):
        raise ValueError(f"{len(numerators)} numerators against {len(denominators)} "
                         "denominators")
    return spread([a / b for a, b in zip(numerators, denominators, strict=True)])


def interleaved(runs: Mapping[str, Callable[[], Any]], repeats: int = REPEATS,
                warmup: bool = False) -> dict[str, list[Any]]:
    """Call each of `runs` in turn, `repeats` times round (ours, theirs, ours, theirs, ...),
    after one untimed call of each when `warmup`; returns each one's results in order.

    A callable returns its own figure (seconds it measured itself, a throughput, or a
    richer result); `timed` wraps one that returns nothing into one that returns its wall
    seconds. Raises `ValueError` for fewer than `REPEATS` repetitions."""
    if repeats < REPEATS:
        raise ValueError(f"repeats = {repeats}: a compared figure needs at least {REPEATS}")
    if warmup:
        for fn in runs.values():
            fn()
    out: dict[str, list[Any]] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, fn in runs.items():
            out[name].append(fn())
    return out


def timed(fn: Callable[[], Any]) -> Callable[[], float]:
    """`fn` made to return the wall seconds of its call."""
    def run() -> float:
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start

    return run


def flagged_spreads(result: Any, path: str = "") -> list[tuple[str, Mapping]]:
    """`(JSON Pointer, object)` of every `spread` object in `result` whose spread is
    flagged."""
    found = []
    if isinstance(result, Mapping):
        if result.get("spread_flagged") is True:
            found.append((path or "/", result))
        for key, value in result.items():
            found += flagged_spreads(value, f"{path}/{key}")
    elif isinstance(result, list):
        for index, value in enumerate(result):
            found += flagged_spreads(value, f"{path}/{index}")
    return found


@dataclasses.dataclass
class Conditions:
    """The machine's state around one benchmark run (module docstring)."""

    load_before: list[float]
    started: float
    started_utc: str
    warnings: list[str] = dataclasses.field(default_factory=list)

    @classmethod
    def start(cls) -> Conditions:
        """Read the load average now; warn on stderr when it exceeds `LOAD_LIMIT`."""
        load = load_average()
        conditions = cls(load, time.perf_counter(), now_utc())
        if load[0] > LOAD_LIMIT:
            conditions.warn(f"load average {load[0]:.2f} before the run exceeds "
                            f"{LOAD_LIMIT:g} on {cpu_count()} CPUs: the timings are "
                            "pessimistic and their ratios may favour either side")
        return conditions

    def warn(self, message: str) -> None:
        """Record a warning for the JSON and print it on stderr now."""
        self.warnings.append(message)
        print(f"[{Path(sys.argv[0]).name}] warning: {message}", file=sys.stderr, flush=True)

    def record(self, result: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The `conditions` object (module docstring); the flagged spreads of `result` are
        added to its warnings."""
        warnings = list(self.warnings)
        for path, figure in flagged_spreads(result or {}):
            message = (f"{path}: spread {figure['spread']:.0%} over {figure['repetitions']} "
                       f"runs (flagged above {SPREAD_LIMIT:.0%} or under {REPEATS} runs)")
            print(f"[{Path(sys.argv[0]).name}] warning: {message}", file=sys.stderr,
                  flush=True)
            warnings.append(message)
        return {
            "load_average_before": self.load_before,
            "load_average_after": load_average(),
            "load_limit": LOAD_LIMIT,
            "loaded": self.load_before[0] > LOAD_LIMIT,
            "cpus": cpu_count(),
            "cpu_model": cpu_model(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "versions": versions(),
            "git": git_commit(),
            "started_utc": self.started_utc,
            "wall_s": round(time.perf_counter() - self.started, 2),
            "warnings": warnings,
        }

    def emit(self, result: dict[str, Any], indent: int | None = 1) -> dict[str, Any]:
        """Print `result` with its `conditions` as one JSON object on stdout; returns it."""
        result = {**result, "conditions": self.record(result)}
        print(json.dumps(result, indent=indent))
        return result
