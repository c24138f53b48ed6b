"""Paired image errors with their uncertainty, from independent batches of renders.

A Monte Carlo image is a random variable, so a comparison never decides from one noisy
number. Two renderings `c` (a candidate) and `t` (the truth) are made in `B` independent
**batches** (seeds); within a batch both use the same seed, hence the same camera rays and
the same random numbers at every path vertex (`renderer.trace.rng.vertex_uniform`): where
the two BRDFs agree their paths agree, and the difference carries little noise.

**The error.** For a region `R` (pixels × channels) and weights `w` fixed before the
batches are drawn, the weighted relative RMS error of the candidate's expected image,

`E² = Σ_R w (E[c] − E[t])² / Σ_R w E[t]²`,

estimated without the bias that noise adds: with `X_b = c_b − t_b`, `D = mean_b X_b`,
`V = var_b X_b` (unbiased), and the same `T`, `V_T` of the truth batches,

`Ê² = Σ_R w (D² − V / B) / Σ_R w (T² − V_T / B)`.

Both sums are unbiased (`E[D²] = (E[c] − E[t])² + Var(X) / B`, and `w` does not depend on
the batches), so noise alone gives `Ê² ≈ 0` whatever the spp, and an exact candidate
(`X_b = 0`) gives exactly 0.

**Two weightings** (`WEIGHTINGS`):

- `pixel` (the default of the comparisons): `w = 1 / (r² + ε²)` per pixel value (pixel and
  channel), with `r` an image independent of the batches (the Mitsuba reference, or a truth
  batch held back for it) and `ε² = 1e-2 · Y²` (`Y` the mean luminance of `r` over the
  pixels kept, as `renderer.statistics.metrics.rel_mse` scales its `ε`). Where `r ≈ E[t]`
  each bright pixel's term in the denominator is about 1, so `E` reads as the **RMS relative
  error per pixel**: a dim wall that is 40 % too dark counts as much as a bright one, and a
  light in view (identical in both renders) cannot hide it. `pixel_weights` makes `w`.
- `energy`: `w = 1`, the relative error of the energy, ruled by the brightest pixels.

Either way `Ê²` is scale-invariant (an image and the same image divided by 10⁴, with its
`r`, give the same value).

**Uncertainty.** The standard error of `Ê²` is the jackknife over batches (leave one batch
out), and the one-sided bounds at confidence `γ` are `Ê² ± q · se` with `q` Student's
quantile with `B − 1` degrees of freedom. `RelativeError` reports `E = √max(Ê², 0)` and the
bounds as square roots.

**Against a fixed image** (`relative_error_to`: Mitsuba's reference): the same estimator
with the truth's variance taken as 0; the reference's own noise is not removed, so at a
finite reference spp the estimate is biased up by it.

**The light a local mode misses** (`missed_share`): `S = 1 − Σ_R E[l] / Σ_R E[g]` of a local
render `l` against a global one `g` (batches of common seeds), a ratio of batch means, with
the same jackknife standard error and Student bounds (`Share`).

**Pairing gain** (`pair_gain`): the variance that two independent renders of `c` and `t` would
give their difference, over the paired difference's, from the same batches.

**Decision** against a tolerance `τ` on `E` (`Decision`): `good` when the upper bound is
within `τ`, `bad` when the lower bound exceeds it, `undecided` otherwise (more batches narrow
the interval).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from common.message_enum import MessageEnum
from renderer.statistics.metrics import REL_MSE_EPS, brightness

WEIGHTINGS = ("pixel", "energy")
"""The error's weightings (module docstring): per-pixel relative, or by energy."""
_TINY = 1e-300


class Decision(MessageEnum):
    """A decision against a tolerance on a bounded estimate; `message` says why."""

    good = "good", "the upper confidence bound is within the tolerance"
    bad = "bad", "the lower confidence bound exceeds the tolerance"
    undecided = "undecided", ("the confidence interval straddles the tolerance (more batches "
                              "narrow it)")

    @classmethod
    def of(cls, lower: float, upper: float, tolerance: float) -> Decision:
        """`good` when `upper <= tolerance`, `bad` when `lower > tolerance`, else
        `undecided`."""
        if upper <= tolerance:
            return cls.good
        return cls.bad if lower > tolerance else cls.undecided

    @classmethod
    def combine(cls, decisions) -> Decision:
        """`bad` if any is bad, `good` if all are good, else `undecided`."""
        decisions = list(decisions)
        if cls.bad in decisions:
            return cls.bad
        return cls.good if all(d is cls.good for d in decisions) else cls.undecided


@dataclasses.dataclass(frozen=True, kw_only=True)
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

    def decide(self, tolerance: float) -> Decision:
        """`Decision` against `tolerance` on `E` (module docstring)."""
        return Decision.of(self.lower, self.upper, tolerance)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Share:
    """A share of light (`missed_share`) with its jackknife standard error `se` and
    one-sided bounds `lower`, `upper` at `confidence`, from `batches` batches."""

    value: float
    lower: float
    upper: float
    se: float
    batches: int
    confidence: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _sums(diff, truth, weights):
    """`(numerator, denominator)` of `Ê²` for batches `(B, n)` of differences and truths
    with weights `(n,)`."""
    b = diff.shape[0]
    d = diff.mean(axis=0)
    t = truth.mean(axis=0)
    v = diff.var(axis=0, ddof=1)
    vt = truth.var(axis=0, ddof=1)
    num = float(np.sum(weights * (d * d - v / b)))
    den = float(np.sum(weights * (t * t - vt / b)))
    return num, max(den, 1e-12 * float(np.sum(weights * t * t)), _TINY)


def student_quantile(confidence: float, dof: int) -> float:
    """The one-sided quantile `q` with `P(T <= q) = confidence` for Student's `t`."""
    from scipy.stats import t as student

    return float(student.ppf(confidence, dof))


def _jackknife(statistic: Callable[[np.ndarray], float], b: int) -> tuple[float, float]:
    """`(statistic of every batch, its jackknife standard error)`; `statistic` maps the
    indices of the batches it uses to a number."""
    full = statistic(np.arange(b))
    keep = ~np.eye(b, dtype=bool)
    loo = np.array([statistic(np.flatnonzero(k)) for k in keep])
    return full, math.sqrt((b - 1) / b * float(np.sum((loo - loo.mean()) ** 2)))


def _check_batches(c, t, confidence):
    if c.shape != t.shape:
        raise ValueError(f"candidate batches {c.shape} and truth batches {t.shape} differ")
    if c.shape[0] < 3:
        raise ValueError(f"need at least 3 batches for an uncertainty, got {c.shape[0]}")
    if not 0.5 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0.5, 1), got {confidence}")


def _flat(images, mask):
    """Batches `(B, ...)` restricted to `mask` (over the leading image axes) and flattened
    to `(B, n)`."""
    b = images.shape[0]
    return (images if mask is None else images[:, mask]).reshape(b, -1)


def _weights_like(weights, shape, mask):
    """The weights `(n,)` of the values of one image of `shape` inside `mask` (1 without
    `weights`)."""
    if weights is None:
        return 1.0
    w = np.broadcast_to(np.asarray(weights, np.float64).reshape(
        np.shape(weights) + (1,) * (len(shape) - np.ndim(weights))), shape)
    if not np.all(np.isfinite(w) & (w >= 0)):
        raise ValueError("error weights must be finite and non-negative")
    return (w if mask is None else w[mask]).reshape(-1)


def pixel_weights(reference, keep=None) -> np.ndarray:
    """The `pixel` weighting's `w = 1 / (r² + ε²)` `(H, W, 3)` of the image `reference`
    (module docstring); `keep`: the pixels `(H, W)` whose brightness sets `ε` (e.g. all but
    the emitters in view; None: every pixel)."""
    r = np.asarray(reference, np.float64)
    if not np.all(np.isfinite(r)):
        raise ValueError("the image that weights the error has non-finite pixels")
    y = brightness(r if keep is None or not np.any(keep) else r[keep])
    return 1.0 / (r * r + REL_MSE_EPS * y * y)


def relative_error(candidate, truth, mask=None, *, weights=None,
                   confidence: float = 0.95) -> RelativeError:
    """`E` of `candidate` against `truth` (module docstring).

    **Arguments:**

    - `candidate`, `truth`: batches of images `(B, H, W, 3)` (or any `(B, ...)`), batch `b`
      of both rendered with the same seed; `B >= 3` (the jackknife leaves one out).
    - `mask`: optional boolean region `(H, W)`; None for the whole image.
    - `weights`: the weight `w` of each value, `(H, W, 3)` or `(H, W)`, fixed before the
      batches (`pixel_weights`); None: `energy` weighting (`w = 1`).
    - `confidence`: `γ` of the one-sided bounds.

    **Returns:** a `RelativeError`.
    """
    c = np.asarray(candidate, np.float64)
    t = np.asarray(truth, np.float64)
    _check_batches(c, t, confidence)
    b = c.shape[0]
    w = _weights_like(weights, c.shape[1:], mask)
    diff, t = _flat(c - t, mask), _flat(t, mask)
    squared, se = _jackknife(lambda k: np.divide(*_sums(diff[k], t[k], w)), b)
    q = student_quantile(confidence, b - 1)
    root = lambda x: math.sqrt(max(x, 0.0))  # noqa: E731
    return RelativeError(value=root(squared), lower=root(squared - q * se),
                         upper=root(squared + q * se), squared=squared, squared_se=se,
                         batches=b, confidence=confidence)


def relative_error_to(candidate, reference, mask=None, *, weights=None,
                      confidence: float = 0.95) -> RelativeError:
    """`E` of the batches `candidate (B, H, W, 3)` against one fixed image `reference
    (H, W, 3)` (module docstring)."""
    c = np.asarray(candidate, np.float64)
    return relative_error(c, np.broadcast_to(np.asarray(reference, np.float64), c.shape), mask,
                          weights=weights, confidence=confidence)


def missed_share(local, global_, mask=None, *, confidence: float = 0.95) -> Share:
    """The share `S = 1 − Σ E[local] / Σ E[global]` of the light of the region `mask` (all
    pixels and channels: None) that the batches `local` miss against the batches `global_`
    `(B, H, W, 3)` of the same seeds (module docstring), with its bounds."""
    lo = np.asarray(local, np.float64)
    gl = np.asarray(global_, np.float64)
    _check_batches(lo, gl, confidence)
    b = lo.shape[0]
    lsum = _flat(lo, mask).sum(axis=1)
    gsum = _flat(gl, mask).sum(axis=1)

    def share(k):
        total = float(gsum[k].sum())
        return 1.0 - float(lsum[k].sum()) / total if total > 0 else 0.0

    value, se = _jackknife(share, b)
    q = student_quantile(confidence, b - 1)
    return Share(value=value, lower=value - q * se, upper=value + q * se, se=se, batches=b,
                 confidence=confidence)


def pair_gain(candidate, truth, mask=None, *, weights=None) -> float:
    """How much the pairing reduces noise: `Σ w (Var c + Var t) / Σ w Var(c − t)` over the
    batches `(B, H, W, 3)` inside `mask`, the variance of the difference of two independent
    renders over that of the paired one (1: no gain; `inf`: the pair's difference has no
    variance, as for an exact candidate)."""
    c = np.asarray(candidate, np.float64)
    t = np.asarray(truth, np.float64)
    w = _weights_like(weights, c.shape[1:], mask)
    paired = float(np.sum(w * _flat(c - t, mask).var(axis=0, ddof=1)))
    independent = float(np.sum(w * (_flat(c, mask).var(axis=0, ddof=1)
                                    + _flat(t, mask).var(axis=0, ddof=1))))
    return independent / paired if paired > 0 else math.inf
