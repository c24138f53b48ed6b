"""The workbench's main job, small: `python -m renderer.compare.demo [OUT]` (what
`./run.sh demo` runs).

Two of the project's scenes (`cornell-glossy`, `glossy-corner`) at 48 x 48 pixels, three
candidate models (`lambert`, `ggx`, `ggx+lambert`), the modes `direct`, `direct+shadows`
and `path`: each ground-truth material is measured and fitted, every mode x model set is
rendered and compared with Mitsuba's reference, each material is decided by paired renders
with common random numbers (the material swapped to a candidate, the others at their
ground truth, in batches of common seeds, with a confidence bound on the error), and the
report is written to `OUT/report.html` (default `out/demo`). A rerun reuses the
measurement, fit and reference caches in `OUT/cache`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from common import compilation_cache
from renderer.compare.material_fits import FitSettings
from renderer.compare.pipeline import CompareOptions, compare_scenes

ROOT = Path(__file__).resolve().parents[2]
SCENES = ("cornell-glossy", "glossy-corner")
OPTIONS = CompareOptions(
    models=("lambert", "ggx", "ggx+lambert"),
    modes=("direct", "direct+shadows", "path"),
    width=48,
    height=48,
    spp=32,
    batches=4,
    max_spp=128,
    reference_spp=512,
    max_depth=6,
    tolerance=0.05,
    scene_pairs=20_000,
    fit=FitSettings(count=4000, starts=2),
)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else ROOT / "out" / "demo"
    compilation_cache.enable()
    start = time.perf_counter()
    results = compare_scenes([ROOT / "scenes" / f"{s}.usda" for s in SCENES], OPTIONS, out,
                             progress=lambda label: print(
                                 f"[{time.perf_counter() - start:6.1f} s] {label}", flush=True))
    failed = 0
    for scene in results.scenes:
        print(f"{Path(scene.scene).name}: selected "
              f"{scene.selection.chosen() if scene.selection else {}}")
        for error in scene.errors:
            print(f"  error: {error}")
            failed += 1
    print(f"report: {out / 'report.html'}  ({time.perf_counter() - start:.0f} s)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
