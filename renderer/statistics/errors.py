"""Paired image errors with their uncertainty, from independent batches of renders.

A Monte Carlo image is a random variable, so a comparison never decides from one noisy
number. Two renderings `c` (a candidate) and `t` (the truth) are made in `B` independent
**batches** (seeds); within a batch both use the same seed, hence the same camera rays and
the same random numbers at every path vertex (`renderer.trace.rng.vertex_uniform`): where
the two BRDFs agree their paths agree, and the difference carries little noise.

**The error.** For a region `R` (pixels × channels), the relative RMS error of the
candidate's expected image,

`E² = Σ_R (E[c] − E[t])² / Σ_R E[t]²`,

estimated without the bias that noise adds: with `X_b = c_b − t_b`, `D = mean_b X_b`,
`V = var_b X_b` (unbiased), and the same `T`, `V_T` of the truth batches,

`Ê² = Σ_R (D² − V / B) / Σ_R (T² − V_T / B)`.

Both sums are unbiased (`E[D²] = (E[c] − E[t])² + Var(X) / B`), so noise alone gives
`Ê² ≈ 0` whatever the spp, and an exact candidate (`X_b = 0`) gives exactly 0. `Ê²` is
scale-invariant (an image and the same image divided by 10⁴ give the same value).

**Uncertainty.** The standard error of `Ê²` is the jackknife over batches (leave one batch
out), and the one-sided bounds at confidence `γ` are `Ê² ± q · se` with `q` Student's
quantile with `B − 1` degrees of freedom. `RelativeError` reports `E = √max(Ê², 0)` and the
bounds as square roots.

**Against a fixed image** (`relative_error_to`: Mitsuba's reference): the same estimator
with the truth's variance taken as 0; the reference's own noise is not removed, so at a
finite reference spp the estimate is biased up by it.

**Decision** against a tolerance `τ` on `E`: `good` when the upper bound is within `τ`,
`bad` when the lower bound exceeds it, `undecided` otherwise (more batches narrow the
interval).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

DECISIONS = ("good", "bad", "undecided")
_TINY = 1e-300


@dataclasses.dataclass(frozen=True)
class RelativeError:
    """`E` (module docstring) with its jackknife standard error and one-sided bounds.

    - `value`, `lower`, `upper`: `E`, and the bounds at `confidence`, as square roots of
      the estimates of `E²` (clipped at 0).
    - `squared`, `squared_se`: the estimate of `E²` and its standard error.
    - `batches`: `B`; `confidence`: `γ`.
    """

    value: float
    lower: float
    upper: float
    squared: float
    squared_se: float
    batches: int
    confidence: float

    def decide(self, tolerance: float) -> str:
        """`good`, `bad` or `undecided` against `tolerance` on `E` (module docstring)."""
        if self.upper <= tolerance:
            return "good"
        if self.lower > tolerance:
            return "bad"
        return "undecided"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _sums(diff, truth):
    """`(numerator, denominator)` of `Ê²` for batches `(B, n)` of differences and truths."""
    b = diff.shape[0]
    d = diff.mean(axis=0)
    t = truth.mean(axis=0)
    v = diff.var(axis=0, ddof=1)
    vt = truth.var(axis=0, ddof=1)
    num = float(np.sum(d * d - v / b))
    den = float(np.sum(t * t - vt / b))
    return num, max(den, 1e-12 * float(np.sum(t * t)), _TINY)


def student_quantile(confidence: float, dof: int) -> float:
    """The one-sided quantile `q` with `P(T <= q) = confidence` for Student's `t`."""
    from scipy.stats import t as student

    return float(student.ppf(confidence, dof))


def relative_error(candidate, truth, mask=None, *, confidence: float = 0.95) -> RelativeError:
    """`E` of `candidate` against `truth` (module docstring).

    **Arguments:**

    - `candidate`, `truth`: batches of images `(B, H, W, 3)` (or any `(B, ...)`), batch `b`
      of both rendered with the same seed; `B >= 3` (the jackknife leaves one out).
    - `mask`: optional boolean region `(H, W)`; None for the whole image.
    - `confidence`: `γ` of the one-sided bounds.

    **Returns:** a `RelativeError`.
    """
    c = np.asarray(candidate, np.float64)
    t = np.asarray(truth, np.float64)
    if c.shape != t.shape:
        raise ValueError(f"candidate batches {c.shape} and truth batches {t.shape} differ")
    if c.shape[0] < 3:
        raise ValueError(f"need at least 3 batches for an uncertainty, got {c.shape[0]}")
    if not 0.5 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0.5, 1), got {confidence}")
    b = c.shape[0]
    if mask is not None:
        c, t = c[:, mask], t[:, mask]
    diff = (c - t).reshape(b, -1)
    t = t.reshape(b, -1)
    num, den = _sums(diff, t)
    squared = num / den
    keep = ~np.eye(b, dtype=bool)
    loo = np.array([np.divide(*_sums(diff[k], t[k])) for k in keep])
    se = math.sqrt((b - 1) / b * float(np.sum((loo - loo.mean()) ** 2)))
    q = student_quantile(confidence, b - 1)
    root = lambda x: math.sqrt(max(x, 0.0))  # noqa: E731
    return RelativeError(root(squared), root(squared - q * se), root(squared + q * se),
                         squared, se, b, confidence)


def relative_error_to(candidate, reference, mask=None, *,
                      confidence: float = 0.95) -> RelativeError:
    """`E` of the batches `candidate (B, H, W, 3)` against one fixed image `reference
    (H, W, 3)` (module docstring)."""
    c = np.asarray(candidate, np.float64)
    return relative_error(c, np.broadcast_to(np.asarray(reference, np.float64), c.shape), mask,
                          confidence=confidence)
