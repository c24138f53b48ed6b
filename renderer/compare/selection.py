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
candidates stay undecided keeps the first good one with status `undecided`; one with no
good candidate keeps its ground truth (`truth`).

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
from renderer.compare.paired import GLOBAL_MODE, PairedRenders
from renderer.statistics.errors import RelativeError, relative_error

MIN_REGION_PIXELS = 4
"""A material covering fewer pixels than this is judged on the whole image alone."""


@dataclasses.dataclass
class CandidateDecision:
    """One candidate model for one material: its `decision`, the errors it rests on
    (`image`, and `region` or None) and the samples per pixel they took."""

    model: str
    decision: str
    image: RelativeError
    region: RelativeError | None
    spp: int

    def to_dict(self) -> dict:
        return {"model": self.model, "decision": self.decision, "spp": self.spp,
                "image": self.image.to_dict(),
                "region": None if self.region is None else self.region.to_dict()}


@dataclasses.dataclass
class MaterialChoice:
    """The selection for one material: the chosen `model` (or `truth`), whether the choice
    is `decided` or `undecided` (a cheaper candidate stayed undecided), and every candidate
    tried, cheapest first."""

    material: str
    model: str
    status: str
    candidates: list[CandidateDecision]

    def to_dict(self) -> dict:
        return {"model": self.model, "status": self.status,
                "candidates": [c.to_dict() for c in self.candidates]}


def combine(decisions: Sequence[str]) -> str:
    """`bad` if any is bad, `good` if all are good, else `undecided`."""
    if "bad" in decisions:
        return "bad"
    return "good" if all(d == "good" for d in decisions) else "undecided"


def rank(models: Sequence[str], cost_ns: Mapping[str, float] | None = None) -> list[str]:
    """`models` cheapest first: fewest parameters, then the measured shading cost, then the
    name."""
    cost_ns = cost_ns or {}
    return sorted(models, key=lambda m: (get_model(m).num_params, cost_ns.get(m, 0.0), m))


def _decide(candidate, truth, mask, tolerance, confidence, spp) -> tuple:
    image = relative_error(candidate, truth, confidence=confidence)
    region = None
    if mask is not None and mask.sum() >= MIN_REGION_PIXELS:
        region = relative_error(candidate, truth, mask, confidence=confidence)
    decisions = [image.decide(tolerance)] + ([region.decide(tolerance)] if region else [])
    return combine(decisions), image, region


def select_materials(
    renders: PairedRenders,
    candidates: Mapping[str, Mapping[str, AbstractBRDF]],
    ranked: Sequence[str],
    masks: Mapping[str, np.ndarray],
    *,
    tolerance: float,
    confidence: float,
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
    - `masks`: per material name, its region `(H, W)` (absent: no pixel).
    - `tolerance`, `confidence`: of the decisions (`renderer.statistics.errors`).
    - `batches`: batches per round; `max_batches`: the most a decision may use.
    - `mode`: the mode decisions are taken in; `label`: a prefix of the set names (so that
      two selections of one comparison, e.g. of two fit weightings, keep their renders).
    - `progress`: optional callable `progress(label)`, once per round.

    **Returns:** `{material name: MaterialChoice}`.
    """
    say = progress or (lambda _label: None)
    spp = renders.spp_per_batch
    state: dict = {}
    count = batches
    while True:
        say(f"selection: {count} batches ({count * spp} spp)")
        truth = renders.batches(mode, "truth", {}, count)

        def stale(material, name, count=count):
            decided = state.get((material, name))
            return decided is None or (decided.decision == "undecided"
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
                verdict, image, region = _decide(images, truth, masks.get(material),
                                                 tolerance, confidence, count * spp)
                state[(material, name)] = CandidateDecision(name, verdict, image, region,
                                                            count * spp)
        pending = any(_walk(material, models, ranked, state, stale)[1]
                      for material, models in candidates.items())
        if not pending or count + batches > max_batches:
            break
        count += batches
    return {material: _choice(material, [state[(material, m)] for m in ranked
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
        if decision == "good":
            return None, pending
        pending |= decision == "undecided"
    return None, pending


def _choice(material: str, tried: list[CandidateDecision]) -> MaterialChoice:
    good = next((c for c in tried if c.decision == "good"), None)
    before = tried[: tried.index(good)] if good else tried
    status = "decided" if all(c.decision == "bad" for c in before) else "undecided"
    return MaterialChoice(material, good.model if good else "truth", status, tried)
