"""Progressive refinement: the radiosity equation solved by shooting (Cohen, Chen, Wallace &
Greenberg 1988), the form factors computed as the shooters need them.

In radiance units (`L = B / π` for a Lambertian surface) the equation is
`L_i = S_i + ρ_i Σ_j F_ij L_j`, `S` the sources (emission `Le` of patches and of light
polygons, which shoot but do not receive, and the first shot `D` of the other lights). Each patch holds its radiance `L` and the part of it not yet
shot, `U`, both starting at `S`. A **pass** takes the `batch` patches of largest unshot power
`A_j Σ_c U_j` (the columns `F[:, j]` of `FormFactorColumns`, computed in one query when they
are new), and shoots them: every receiver gains `ΔL_i = ρ_i Σ_j F_ij U_j`, added to its `L`
and its `U`, and the shooters' `U` drops to 0.

**Stopping rule.** Passes go on until the unshot power is at most `tol` of the sources'
power (`residual = Σ A U / Σ A S`, in the sum over colour channels), or `max_passes`. The
light still unshot then adds at most `residual / (1 - ρ_max)` of the sources' power to the
image, spread over the scene; the `residual` is reported.

**Bounces** (`bounces = k`, a path tracer's `max_depth = k + 1`): in place of the largest
first, passes shoot generation by generation (all of `Le` first, then all that it gave plus
`D`, ...), `k` generations: the light of at most `k` diffuse bounces, as Mitsuba counts
depth (`max_depth = 2` is direct light).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from renderer.integrators.radiosity.form_factors import FormFactorColumns

DEFAULT_TOL = 1e-3
"""Unshot power, as a fraction of the sources' power, where shooting stops."""
MAX_PASSES = 100_000


class Shooting(NamedTuple):
    """What `shoot` computes: the `radiance (P, 3)` float32, the `passes` and the patches
    shot (`shots`, counting each time), the `residual` (unshot over source power) after the
    last pass, and the residual after each pass (`history`)."""

    radiance: np.ndarray
    passes: int
    shots: int
    residual: float
    history: tuple[float, ...]


def _shoot(columns: FormFactorColumns, shooters, unshot, into: np.ndarray) -> None:
    """Add to `into` (`(P, 3)`, only the receivers' rows) what `shooters` give with the
    unshot radiance `unshot (K, 3)`."""
    rho = columns.patches.reflectance[columns.receivers]
    into[columns.receivers] += rho * (columns(shooters) @ unshot.astype(np.float32))


def shoot(columns: FormFactorColumns, direct=None, *, tol: float = DEFAULT_TOL,
          bounces: int | None = None, max_passes: int = MAX_PASSES,
          on_pass: Callable[[], None] | None = None) -> Shooting:
    """Solve for the patches' radiance by shooting (module docstring).

    **Arguments:**

    - `columns`: the form factors of the patches (`columns.patches`: reflectance) and
      the shooters' areas and emission (patches, then light polygons).
    - `direct`: `D (P, 3)` of `renderer.integrators.radiosity.first_shot` (default 0).
    - `tol`: the stopping rule's fraction of unshot power.
    - `bounces`: None: shoot the largest first until `tol`; `k >= 0`: `k` generations.
    - `max_passes`: most passes.
    - `on_pass`: called after each pass (a progress bar's `update`).
    """
    if bounces is not None and bounces < 0:
        raise ValueError(f"bounces must be >= 0 or None, got {bounces!r}")
    if not tol >= 0:
        raise ValueError(f"tol must be >= 0, got {tol!r}")
    p = columns.patches
    area = columns.shooter_area.astype(np.float64)
    emission = columns.shooter_emission.astype(np.float64)
    direct = np.zeros_like(emission) if direct is None else np.concatenate(
        [direct, np.zeros((area.size - p.count, 3))]).astype(np.float64)
    sources = emission + direct if bounces is None else emission
    radiance, unshot = sources.copy(), sources.copy()
    total = float(area @ (emission + direct).sum(axis=1))

    def residual():
        return float(area @ unshot.sum(axis=1)) / total if total > 0 else 0.0

    passes = shots = 0
    history = []
    if bounces is None:
        while passes < max_passes and residual() > tol:
            power = area * unshot.sum(axis=1)
            live = np.flatnonzero(power > 0)
            shooters = live[np.argsort(-power[live], kind="stable")[: columns.batch]]
            sent = unshot[shooters].copy()
            unshot[shooters] = 0.0
            gain = np.zeros_like(radiance)
            _shoot(columns, shooters, sent, gain)
            radiance += gain
            unshot += gain
            passes, shots = passes + 1, shots + shooters.size
            history.append(residual())
            if on_pass is not None:
                on_pass()
    else:
        for generation in range(bounces):
            gain = direct.copy() if generation == 0 else np.zeros_like(radiance)
            live = np.flatnonzero(area * unshot.sum(axis=1) > 0)
            for start in range(0, live.size, columns.batch):
                if passes >= max_passes:
                    break
                shooters = live[start : start + columns.batch]
                _shoot(columns, shooters, unshot[shooters], gain)
                passes, shots = passes + 1, shots + shooters.size
                if on_pass is not None:
                    on_pass()
            radiance += gain
            unshot = gain
            history.append(residual())
    return Shooting(radiance[: p.count].astype(np.float32), passes, shots, residual(),
                    tuple(history))
