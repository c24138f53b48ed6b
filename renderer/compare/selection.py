"""Per-material model selection, decided by the materials and not by Monte Carlo noise.

For each material with a ground truth, one at a time: the scene is rendered in the global
mode with that material swapped to a candidate and every other material at its ground
truth, in the same batches (seeds) as the truth render (`renderer.compare.paired`). The
candidate's error is `E` of `renderer.statistics.errors` over the whole image and over the
material's own region (the pixels whose primary hit is the material), with its confidence
bounds; each gives `good`, `bad` or `undecided` against the tolerance, and the candidate is

- `good` when both are good (the image alone when the material covers no pixel),
- `bad` when either is bad,
- `undecided` otherwise.

Candidates are tried cheapest first (`rank`: fewest parameters, then the measured shading
cost); the material takes the first good one. While a cheaper candidate is undecided, the
comparison adds `batches` more batches for the truth and the undecided candidates, until
each is decided or the samples per pixel reach `max_spp`. A material whose cheaper
candidates stay undecided keeps the first good one with `Status.undecided`; one with no
good candidate keeps its ground truth (`truth`). Each decision also records how much the
pairing reduced the variance of the difference (`renderer.statistics.errors.pair_gain`).

The candidates are rendered in **waves**: each wave renders the next candidate that every
material's walk needs, all at once (`PairedRenders.prefetch`: units of work, in parallel on
a cluster), so the decisions are those of walking each material in turn, with the renders
of many materials in flight together.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from brdf import AbstractBRDF, get_model
from common.message_enum import MessageEnum
from renderer.compare.paired import GLOBAL_MODE, PairedRenders, rounds
from renderer.compare.regions import PixelRegions
from renderer.statistics.errors import Decision, RelativeError, pair_gain, relative_error


class Status(MessageEnum):
    """Whether a material's choice is final; `message` says what it means."""

    decided = "decided", "every cheaper candidate was decided bad"
    undecided = "undecided", ("a cheaper candidate stayed undecided at the largest sample "
                              "count (`max_spp`)")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ErrorSettings:
    """How errors are measured and decided: the `tolerance` on `E`, the `confidence` of its
    bounds, and the per-value `weights` `(H, W, 3)` (the `pixel` weighting's; None:
    `energy`)."""

    tolerance: float
    confidence: float
    weights: np.ndarray | None = None

    def error(self, candidate, truth, mask) -> RelativeError:
        """`E` of the batches `candidate` against `truth` over `mask`."""
        return relative_error(candidate, truth, mask, weights=self.weights,
                              confidence=self.confidence)


@dataclasses.dataclass(frozen=True, kw_only=True)
class CandidateDecision:
    """One candidate model for one material: its `decision`, the errors it rests on
    (`image`, and `region` or None), the samples per pixel they took, and `pair_gain`: the
    variance of two independent renders over that of the pair (`pair_gain`), on the region
    (on the image when the material has none)."""

    model: str
    decision: Decision
    image: RelativeError
    region: RelativeError | None
    spp: int
    pair_gain: float

    def to_dict(self) -> dict:
        return {"model": self.model, "decision": self.decision.value, "spp": self.spp,
                "image": self.image.to_dict(),
                "region": None if self.region is None else self.region.to_dict(),
                "pair_gain": self.pair_gain}


@dataclasses.dataclass(frozen=True, kw_only=True)
class MaterialChoice:
    """The selection for one material: the chosen `model` (or `truth`), its `status`, and
    every candidate tried, cheapest first."""

    material: str
    model: str
    status: Status
    candidates: tuple[CandidateDecision, ...]

    def to_dict(self) -> dict:
        return {"model": self.model, "status": self.status.value,
                "candidates": [c.to_dict() for c in self.candidates]}

    @property
    def label(self) -> str:
        """The chosen model, with `?` when the choice is undecided (for one-line summaries)."""
        return self.model + ("" if self.status is Status.decided else "?")


def rank(models: Sequence[str], cost_ns: Mapping[str, float] | None = None) -> list[str]:
    """`models` cheapest first: fewest parameters, then the measured shading cost, then the
    name."""
    cost_ns = cost_ns or {}
    return sorted(models, key=lambda m: (get_model(m).num_params, cost_ns.get(m, 0.0), m))


def decide(model: str, candidate, truth, region: np.ndarray | None, image: np.ndarray,
           settings: ErrorSettings, spp: int) -> CandidateDecision:
    """The decision on a candidate's batches against the truth's (module docstring): on the
    `image` mask and on `region` (None: the image alone)."""
    on_image = settings.error(candidate, truth, image)
    on_region = None if region is None else settings.error(candidate, truth, region)
    decisions = [on_image.decide(settings.tolerance)]
    if on_region is not None:
        decisions.append(on_region.decide(settings.tolerance))
    return CandidateDecision(model=model, decision=Decision.combine(decisions), image=on_image,
                             region=on_region, spp=spp,
                             pair_gain=pair_gain(candidate, truth,
                                                 image if region is None else region,
                                                 weights=settings.weights))


def select_materials(
    renders: PairedRenders,
    candidates: Mapping[str, Mapping[str, AbstractBRDF]],
    ranked: Sequence[str],
    regions: PixelRegions,
    settings: ErrorSettings,
    *,
    batches: int,
    max_batches: int,
    mode: str = GLOBAL_MODE,
    label: str = "",
    progress: Callable[[str], None] | None = None,
) -> dict[str, MaterialChoice]:
    """Choose a model per material (module docstring).

    **Arguments:**

    - `renders`: the scene's paired renders (its ground truths are the set `truth`).
    - `candidates`: per material name, the fitted model of each candidate name.
    - `ranked`: candidate names, cheapest first (`rank`).
    - `regions`: the view's pixel regions (`renderer.compare.regions`).
    - `settings`: tolerance, confidence and weights of the errors.
    - `batches`: batches per round; `max_batches`: the most a decision may use.
    - `mode`: the mode decisions are taken in; `label`: a prefix of the set names (so that
      two selections of one comparison, e.g. of two fit weightings, keep their renders).
    - `progress`: optional callable `progress(label)`, once per round.

    **Returns:** `{material name: MaterialChoice}`.
    """
    say = progress or (lambda _label: None)
    spp = renders.spp_per_batch
    state: dict = {}
    for count in rounds(batches, max_batches):
        say(f"selection: {count} batches ({count * spp} spp)")
        truth = renders.batches(mode, "truth", {}, count)

        def stale(material, name, count=count):
            decided = state.get((material, name))
            return decided is None or (decided.decision is Decision.undecided
                                       and decided.spp < count * spp)

        while True:  # one wave: the next candidate of every material, rendered at once
            wave = {}
            for material, models in candidates.items():
                name, _ = _walk(material, models, ranked, state, stale)
                if name is not None:
                    wave[material] = name
            if not wave:
                break
            sets = {material: (f"{label}{material}={name}", {material: candidates[material][name]})
                    for material, name in wave.items()}
            renders.prefetch([(mode, set_name, models, count)
                              for set_name, models in sets.values()])
            for material, name in wave.items():
                images = renders.batches(mode, *sets[material], count)
                state[(material, name)] = decide(name, images, truth, regions.judged(material),
                                                 regions.image, settings, count * spp)
        pending = any(_walk(material, models, ranked, state, stale)[1]
                      for material, models in candidates.items())
        if not pending:
            break
    return {material: choice(material, [state[(material, m)] for m in ranked
                                        if (material, m) in state])
            for material in candidates}


def _walk(material, models, ranked, state, stale) -> tuple[str | None, bool]:
    """A material's candidates cheapest first, as far as the decisions at hand go:
    `(the first candidate to render now, or None when a good one is reached or none is
    left; whether an undecided one was passed)`."""
    pending = False
    for name in (m for m in ranked if m in models):
        if stale(material, name):
            return name, pending
        decision = state[(material, name)].decision
        if decision is Decision.good:
            return None, pending
        pending |= decision is Decision.undecided
    return None, pending


def choice(material: str, tried: Sequence[CandidateDecision]) -> MaterialChoice:
    """The choice from the candidates `tried` cheapest first (module docstring): the first
    good one (else `truth`), `decided` when every one before it is bad."""
    tried = tuple(tried)
    good = next((c for c in tried if c.decision is Decision.good), None)
    before = tried[: tried.index(good)] if good else tried
    status = (Status.decided if all(c.decision is Decision.bad for c in before)
              else Status.undecided)
    return MaterialChoice(material=material, model=good.model if good else "truth",
                          status=status, candidates=tried)
