"""Fitting many sample files with many models and solvers: what `brdf-fit fit` runs.

Files are read first, in any format of `fitting.formats`; a file that cannot be read or
holds nothing to fit is reported (its `FileFits.error` names the file) and the others go on.
Then, for every (model, solver), the good files are fitted in fit groups of `group_size`
files (`fitting.units`: one batched solve each, all padded to one size, so a model compiles
once however many files there are), the units of work that run in this process or on a Dask
cluster (`client`, `common.units`). A group that fails (on a cluster: after its retries on
other workers) is reported for each of its files, and the other groups go on. With a
`cache_dir`, each group's fits are kept there as it finishes (`common.content_cache`, keyed by
the content of its files and options), so a batch run again, or interrupted and restarted,
fits only what is missing. A file whose selection finds no usable fit is reported the same
way, without stopping the others.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from collections.abc import Sequence
from pathlib import Path

from brdf import get_model
from common.content_cache import Cache
from common.units import RETRIES, Runner
from fitting.fitter import check_fittable, size_class

from . import formats
from .losses import LOSSES
from .result import FitResult
from .samples import Samples
from .select import Selection, selection_from_results
from .solvers import solver_info
from .units import GROUP_SIZE, FitSpec, group_results, group_unit, groups, samples_key


@dataclasses.dataclass
class FileFits:
    """The fits of one samples file (or the error that stopped it)."""

    path: Path
    samples: Samples | None = None
    results: list[FitResult] = dataclasses.field(default_factory=list)
    selection: Selection | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        """Whether the file was read and fitted, every fit without failure."""
        return self.error is None and not any(r.failed for r in self.results)


def load_for_fitting(path: Path) -> FileFits:
    """Read one file (any format of `fitting.formats`) and check it can be fitted; errors
    are recorded, not raised."""
    try:
        samples = formats.read(path)
        check_fittable(samples, str(path))
    except (OSError, ValueError) as exc:
        return FileFits(Path(path), error=str(exc))
    return FileFits(Path(path), samples)


class UnusableName(ValueError):
    """A model, solver or loss name that cannot be used; `what` says which of the three
    (`"model"`, `"solver"` or `"loss"`) and the message names it and the known ones."""

    def __init__(self, what: str, message: str):
        super().__init__(message)
        self.what = what


def check_names(models: Sequence[str], solvers: Sequence[str], loss: str) -> None:
    """`UnusableName` for a model (unknown, or a sum that repeats a lobe), solver or loss name
    that cannot be used."""
    checks = [("model", get_model, name) for name in models]
    checks += [("solver", solver_info, name) for name in solvers]
    for what, check, name in checks:
        try:
            check(name)
        except ValueError as exc:
            raise UnusableName(what, str(exc)) from None
    if loss not in LOSSES:
        raise UnusableName("loss", f"unknown loss {loss!r}; known: {', '.join(LOSSES)}")


def fit_files(
    paths: Sequence[Path],
    models: Sequence[str],
    *,
    solvers: Sequence[str] = ("lm",),
    loss: str = "log",
    starts: int = 8,
    seed: int = 0,
    select: bool = False,
    tolerance: float = 0.1,
    progress: bool = True,
    client=None,
    cache_dir=None,
    group_size: int = GROUP_SIZE,
    retries: int = RETRIES,
) -> list[FileFits]:
    """Fit every file with every model and solver (module docstring).

    **Arguments:**

    - `paths`: samples files (any format of `fitting.formats`).
    - `models`, `solvers`: registry model names and solver names.
    - `loss`, `starts`, `seed`: as in `fitting.fit_batch`.
    - `select`: also choose a model per file (`fitting.select`), among the `lm`-or-first
      solver's results, with relative `tolerance` on the loss.
    - `progress`: show a progress bar of the fit groups (done, running, failed).
    - `client`: a `distributed.Client` to run the fit groups on (None: this process).
    - `cache_dir`: where each group's fits are kept as it finishes (None: nowhere).
    - `group_size`: files per fit group; `retries`: further tries of a failing group on
      other workers of a cluster.

    **Returns:** one `FileFits` per path, in order; failed files carry `error`. The
    results are the same wherever the groups run.
    """
    if not (isinstance(tolerance, int | float) and math.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance: must be a finite number >= 0, got {tolerance!r}")
    check_names(models, solvers, loss)
    groups(len(paths), group_size)  # a bad group size fails here, before any work
    files = [load_for_fitting(Path(p)) for p in paths]
    good = [f for f in files if f.ok]
    if good:
        _fit_groups(good, models, solvers, loss, starts, seed, group_size,
                    Runner(client, retries=retries, progress=progress),
                    Cache(cache_dir) if cache_dir is not None else None)
    if select:
        for f in good:
            first = [r for r in f.results if r.solver == solvers[0] and not r.failed]
            if first:
                f.selection = selection_from_results(first, f.samples, tolerance)
            elif f.error is None:
                f.error = f"{f.path}: selection: no {solvers[0]} fit succeeded"
    return files


def _read_group(text: str, files: int) -> list[dict]:
    """A cached fit group's fits, one per file of the group (raises, so that the cache
    recomputes it, for a file that does not hold them: not JSON, not fits, or another
    number of them)."""
    value = json.loads(text)
    if not isinstance(value, list) or len(value) != files:
        raise ValueError(f"expected a list of {files} fits, found "
                         f"{len(value) if isinstance(value, list) else type(value).__name__}")
    group_results(value)
    return value


def _fit_groups(good: list[FileFits], models, solvers, loss, starts, seed, group_size,
                runner: Runner, cache: Cache | None) -> None:
    """Fit the good files in fit groups (cached ones read back), results in (model, solver)
    order per file."""
    size = size_class(max(len(f.samples) for f in good))
    keys = [samples_key(f.samples) for f in good]
    jobs = []  # (model, solver, the group's files, its unit)
    for model in models:
        for solver in solvers:
            spec = FitSpec(loss, solver, starts, seed, size)
            for members in groups(len(good), group_size):
                unit = group_unit(model, [good[i].samples for i in members],
                                  [keys[i] for i in members], spec,
                                  f"{model} / {solver} on files {members.start + 1}-"
                                  f"{members.stop} of {len(good)}")
                jobs.append((model, solver, [good[i] for i in members], unit))
    found = {}
    for _, _, members, unit in jobs:
        cached = cache.load_text("fit-groups", unit.key,
                                 functools.partial(_read_group, files=len(members))) \
            if cache else None
        if cached is not None:
            found[unit.key] = cached
    todo = [unit for *_, unit in jobs if unit.key not in found]
    store = None if cache is None else (
        lambda unit, value: cache.store_text("fit-groups", unit.key, json.dumps(value)))
    for outcome in runner.run(todo, on_result=store, desc="fitting"):
        found[outcome.unit.key] = outcome.value if outcome.ok else outcome.error
    for model, solver, members, unit in jobs:
        value = found[unit.key]
        if isinstance(value, str):  # the group's error
            for f in members:
                problem = f"{f.path}: {model} / {solver}: {value}"
                f.error = problem if f.error is None else f"{f.error}; {problem}"
            continue
        for f, r in zip(members, group_results(value), strict=True):
            r.source = str(f.path)
            f.results.append(r)


def exportable(files: Sequence[FileFits]) -> tuple[dict[str, FitResult], list[str]]:
    """The fit to export per file (its selection, or else its lowest-loss fit), by file stem,
    and why the others are not exported: a file without a successful fit, or whose fit was
    scaled (`FitResult.scale`), since its parameters do not describe the data's level.
    Failed fits are never exported."""
    chosen, skipped = {}, []
    for f in files:
        usable = [r for r in f.results if not r.failed]
        if not usable:
            if f.results:
                skipped.append(f"{f.path}: no fit succeeded")
            continue
        best = f.selection.best.result if f.selection else min(usable, key=lambda r: r.value)
        if best.scale != 1.0:
            skipped.append(f"{f.path}: {best.model} was fitted to the values divided by "
                           f"{best.scale:g}; its parameters do not describe the data")
            continue
        chosen[f.path.stem] = best
    return chosen, skipped
