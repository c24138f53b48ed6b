"""Start-up of the commands: `--help`, and a warm one-file fit against the JAX import plus the
solve; prints one JSON object.

- **`help`**: wall seconds of `brdf-fit --help`, `brdf-fit fit --help`, `brdf-scene --help`
  and `brdf-scene render --help`, each a fresh interpreter running the console script's
  code, best of `--repeat`; beside them the bare interpreter (`python -c pass`). Target: every
  `--help` under 0.5 s.
- **`warm_fit`**: wall seconds of `brdf-fit fit FILE --model ggx` on one `.npz` of
  `--count` noise-free GGX samples, with JAX's persistent compilation cache already holding
  the solve (a first, cold run fills it), best of `--repeat`; against the reference, the
  seconds a fresh interpreter takes to `import jax` (best of `--repeat`) plus the fit's own
  solve time (`FitResult.time_compile`, the cache read, plus `time_run`). Target: the warm
  fit takes at most the reference (`ratio <= 1`); the difference is what the command adds
  (the interpreter, typer, NumPy, equinox and our modules, reading the file, writing JSON).
  The warm fit and the `import jax` are run interleaved (`conditions.interleaved`), and
  `ratio` is the median of the per-repetition ratios with its min and max
  (`conditions.spread`); `warm_s`, `jax_import_s` and `solve_s` are medians.

Prints one JSON object with the run's `conditions`.

Run: `.venv/bin/python benchmarks/bench_startup.py [--repeat 5] [--count 20000] [--quick]`
(`--quick`: 3 repetitions, 5,000 samples)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from conditions import Conditions, interleaved, ratio_spread

ROOT = Path(__file__).resolve().parents[1]
HELP_TARGET_S = 0.5
COMMANDS = {
    "brdf-fit --help": ("fitting.cli", ["--help"]),
    "brdf-fit fit --help": ("fitting.cli", ["fit", "--help"]),
    "brdf-scene --help": ("renderer.cli", ["--help"]),
    "brdf-scene render --help": ("renderer.cli", ["render", "--help"]),
}


def _console(module: str) -> list[str]:
    """The command line that runs a console script's code (`from MODULE import main; main()`)."""
    return [sys.executable, "-c", f"from {module} import main; main()"]


def wall(argv: list[str], repeat: int, env: dict | None = None) -> float:
    """Best wall seconds of `repeat` runs of `argv` (each must succeed)."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        subprocess.run(argv, cwd=ROOT, env=env, check=True, capture_output=True)
        best = min(best, time.perf_counter() - start)
    return best


def write_samples(path: Path, count: int) -> None:
    """`count` noise-free samples of GGX (alpha 0.2, f0 0.9/0.6/0.3) on the uniform plan."""
    import numpy as np

    from brdf import GGX, Schlick
    from fitting import Samples, plans, save

    plan = plans.uniform(count, seed=1)
    model = GGX(0.2, fresnel=Schlick([0.9, 0.6, 0.3]))
    value = np.asarray(model.eval(plan.wi.astype(np.float32), plan.wo.astype(np.float32)))
    save(Samples(plan.wi, plan.wo, value, plan.weight, {"source": "bench_startup"}), path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=None,
                        help="runs per figure (best kept; repetitions of the ratio; default 5)")
    parser.add_argument("--count", type=int, default=None,
                        help="samples in the fitted file (default 20000)")
    parser.add_argument("--quick", action="store_true", help="3 repetitions, 5,000 samples")
    args = parser.parse_args()
    repeat = args.repeat or (3 if args.quick else 5)
    count = args.count or (5000 if args.quick else 20000)
    conditions = Conditions.start()

    bare = wall([sys.executable, "-c", "pass"], repeat)
    helps = {name: wall(_console(module) + argv, repeat)
             for name, (module, argv) in COMMANDS.items()}

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        samples, out = tmp / "ggx.npz", tmp / "fits.json"
        write_samples(samples, count)
        env = {**os.environ, "BRDF_JAX_CACHE": str(tmp / "jax-cache")}
        fit = _console("fitting.cli") + ["fit", str(samples), "--model", "ggx",
                                         "--no-progress", "-o", str(out)]
        cold = wall(fit, 1, env)

        def warm_fit():
            seconds = wall(fit, 1, env)
            (result,) = json.loads(out.read_text())
            return seconds, result

        runs = interleaved({"warm_fit": warm_fit,
                            "jax_import": lambda: wall([sys.executable, "-c", "import jax"], 1)},
                           repeat)
    warm = [seconds for seconds, _ in runs["warm_fit"]]
    results = [result for _, result in runs["warm_fit"]]
    solve = [r["time_compile"] + r["time_run"] for r in results]
    reference = [j + s for j, s in zip(runs["jax_import"], solve, strict=True)]
    ratio = ratio_spread(warm, reference)
    slowest_help = max(helps.values())
    median = statistics.median
    conditions.emit({
        "benchmark": "startup",
        "quick": args.quick,
        "help": {"seconds": helps, "bare_interpreter_s": bare, "slowest_s": slowest_help,
                 "target_s": HELP_TARGET_S, "meets_target": slowest_help < HELP_TARGET_S},
        "warm_fit": {
            "samples": count, "repetitions": repeat, "cold_s": cold, "warm_s": median(warm),
            "jax_import_s": median(runs["jax_import"]), "solve_s": median(solve),
            "solve_compile_s": median(r["time_compile"] for r in results),
            "solve_run_s": median(r["time_run"] for r in results),
            "reference_s": median(reference), "overhead_s": median(warm) - median(reference),
            "ratio": ratio, "target_ratio": 1.0, "meets_target": ratio["median"] <= 1.0,
            "status": results[-1]["status"],
        },
    })


if __name__ == "__main__":
    main()
