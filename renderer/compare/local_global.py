"""Local against global illumination: what each local mode misses, per material region.

For each local mode (`direct`, `direct+shadows`, `opengl`), its render with the ground
truths is compared with the `path` render of the same truths, batch by batch with common
seeds (`renderer.compare.paired`), over the whole image without the emitters in view and
over each material's region (`renderer.compare.regions`). Each region gets

- a **verdict** from the paired error `E` (`renderer.statistics.errors`, weighted as the
  selection's: by default the RMS relative error per pixel) against the tolerance:
  `local suffices` when its upper bound is within it, `needs global illumination` when
  its lower bound exceeds it, `undecided` otherwise;
- next to it, the **share of the region's light that the mode misses**,
  `1 − Σ local / Σ path` with its bounds (`renderer.statistics.errors.missed_share`): the
  light that reaches the region only by interreflection (and, without shadow rays, minus
  the light the shadows would have removed).

A surface lit only by interreflection (the Cornell box's ceiling under `direct`) has a
local render of 0 there: `E = 1` and a missed share of 1, whatever lights the camera sees.

The decisions run in the selection's **adaptive batches**: a mode with an undecided region
gets `batches` more batches of both renders, until every region is decided or the samples
per pixel reach `max_spp`; the `path` batches are the selection's own truth batches.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence

from renderer.compare.paired import GLOBAL_MODE, PairedRenders, rounds
from renderer.compare.regions import PixelRegions
from renderer.compare.selection import ErrorSettings
from renderer.statistics.errors import Decision, RelativeError, Share, missed_share

VERDICTS = {Decision.good: "local suffices", Decision.bad: "needs global illumination",
            Decision.undecided: "undecided"}
"""What each decision on a local mode's error says about the region."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class RegionVerdict:
    """One local mode on one region: the `decision` on its paired `error` against `path`,
    the `missed` share of the region's light, the `flip` of the mode's truth render against
    the Mitsuba reference over the region (None when not measured), and the samples per
    pixel they took."""

    decision: Decision
    error: RelativeError
    missed: Share
    spp: int
    pixels: int
    flip: float | None = None

    @property
    def verdict(self) -> str:
        """`VERDICTS[decision]`."""
        return VERDICTS[self.decision]

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "decision": self.decision.value,
                "error": self.error.to_dict(), "missed": self.missed.to_dict(),
                "spp": self.spp, "pixels": self.pixels, "flip": self.flip}


@dataclasses.dataclass(frozen=True, kw_only=True)
class LocalAgainstGlobal:
    """One local mode: its `RegionVerdict` on the `image` (emitters left out) and on each
    material region (`regions`, by material name)."""

    mode: str
    image: RegionVerdict
    regions: dict[str, RegionVerdict]

    def parts(self) -> list[RegionVerdict]:
        return [self.image, *self.regions.values()]

    def to_dict(self) -> dict:
        return {"mode": self.mode, "image": self.image.to_dict(),
                "regions": {n: v.to_dict() for n, v in self.regions.items()}}


def judge(mode: str, local, global_, regions: PixelRegions, settings: ErrorSettings,
          spp: int) -> LocalAgainstGlobal:
    """The verdicts of the local batches `local` against the `path` batches `global_`
    `(B, H, W, 3)` on the image and every material region of `regions`."""

    def verdict(mask) -> RegionVerdict:
        error = settings.error(local, global_, mask)
        return RegionVerdict(decision=error.decide(settings.tolerance), error=error,
                             missed=missed_share(local, global_, mask,
                                                 confidence=settings.confidence),
                             spp=spp, pixels=int(mask.sum()))

    return LocalAgainstGlobal(
        mode=mode, image=verdict(regions.image),
        regions={name: verdict(regions.judged(name)) for name in regions.materials
                 if regions.judged(name) is not None})


def local_against_global(
    renders: PairedRenders,
    modes: Sequence[str],
    regions: PixelRegions,
    settings: ErrorSettings,
    *,
    batches: int,
    max_batches: int,
    progress: Callable[[str], None] | None = None,
) -> dict[str, LocalAgainstGlobal]:
    """Each local mode of `modes` against `path` (module docstring), in rounds of
    `batches` batches up to `max_batches`. **Returns:** `{mode: LocalAgainstGlobal}`."""
    say = progress or (lambda _label: None)
    local = [m for m in modes if m != GLOBAL_MODE]
    spp = renders.spp_per_batch
    out: dict[str, LocalAgainstGlobal] = {}
    for count in rounds(batches, max_batches):
        if not local:
            break
        say(f"local against global: {count} batches ({count * spp} spp)")
        renders.prefetch([(m, "truth", {}, count) for m in [GLOBAL_MODE, *local]])
        global_ = renders.batches(GLOBAL_MODE, "truth", {}, count)
        for mode in local:
            out[mode] = judge(mode, renders.batches(mode, "truth", {}, count), global_,
                              regions, settings, count * spp)
        local = [m for m in local
                 if any(p.decision is Decision.undecided for p in out[m].parts())]
    return {m: out[m] for m in modes if m in out}


def with_flip(verdicts: Mapping[str, LocalAgainstGlobal],
              flips: Mapping[str, Mapping[str, float]]) -> dict[str, LocalAgainstGlobal]:
    """`verdicts` with each region's FLIP from `flips[mode]` (`"image"` and material names;
    modes and regions without one keep None)."""

    def add(mode, name, v):
        return dataclasses.replace(v, flip=flips.get(mode, {}).get(name))

    return {mode: dataclasses.replace(
        lg, image=add(mode, "image", lg.image),
        regions={n: add(mode, n, v) for n, v in lg.regions.items()})
        for mode, lg in verdicts.items()}
