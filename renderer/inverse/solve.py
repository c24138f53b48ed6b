"""Fit materials to an image: the compiled Levenberg-Marquardt solve and its results.

```python
from renderer import load_stage
from renderer.inverse import ImageFitOptions, fit_image, read_target
scene = load_stage("scenes/glossy-corner.usda").scene
target = read_target("target.exr")
fit = fit_image(scene, target, ["/World/Looks/Floor", "/World/Looks/Copper"],
                ["lambert", "ggx-conductor"], options=ImageFitOptions(mode="path", spp=8))
print(fit.results["/World/Looks/Copper"].summary())
```

**The solve** is `fitting.lm.least_squares` with `fitting.lm.LevenbergMarquardt` on the pixel residuals of
`renderer.inverse.problem.ImageObjective`, band by band, with the Jacobian from forward
mode. The whole solve (every render, its derivatives, the normal equations and the steps)
is one program, compiled ahead of time once per scene structure, unknowns, image shape and
options and kept for the process (`compile_s`; near 0 when kept); the integrator's arrays
are its arguments. At the optimum the same program computes the uncertainty
(`fitting.lm.uncertainty`: `s² (JᵀJ)⁻¹` over the pixels used, one standard deviation per
parameter in natural units; `inf` for a parameter the image does not determine).

**What it returns** (`ImageFit`): a `fitting.FitResult` per material, as the sample fits
write them (the image losses `rel`, `log`, `l2` at the optimum, the solver's steps and
status, the uncertainty; the solve is joint, so every material's `time_compile` is the
solve's and `time_run` its run time divided by the number of materials, as a batched
sample fit reports them), the fitted light scales, the fitted scene, its render with the
solve's random numbers (the last evaluation's image), and a **check** at fresh seeds and
more samples (`check_spp` per batch, `check_batches` batches): the relative RMS error
against the target with a confidence interval (`renderer.statistics.errors.relative_error_to`)
and every image loss of the batches' mean. The check tells the fit from the noise it was
made with: a fit that only matched its own random numbers loses there.

**Trajectory.** Each evaluation reports its point and `Σ r²` to the host
(`jax.debug.callback`); `ImageFit.trajectory` lists the accepted points (the start and
every downhill step, as the solver accepts them) with their time since the run began, and
`progress` (a callable, e.g. a `common.progress` bar's `update`) is called once per evaluation.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from common.aot_cache import AotCache
from common.units import Runner
from fitting.lm import LevenbergMarquardt, least_squares, uncertainty
from fitting.result import FitResult
from fitting.termination import Termination
from renderer import trace
from renderer.compare.paired import render_options
from renderer.inverse.problem import (
    IMAGE_LOSSES,
    ImageObjective,
    Unknowns,
    image_losses,
    with_unknowns,
)
from renderer.inverse.targets import Target
from renderer.rendering import CHUNK_SAMPLES, render
from renderer.scene import Scene
from renderer.statistics.errors import RelativeError, relative_error_to

FIT_MODES = ("direct", "direct+shadows", "path")
INITIAL_DAMPING = 1.0
"""Levenberg-Marquardt's first damping, relative to the largest diagonal entry of `JᵀJ`."""
CHECK_SEED_STRIDE = 7919
"""Check batch `b` of a fit seeded `s` renders with seed `s + CHECK_SEED_STRIDE · (b + 1)`."""


@dataclasses.dataclass(frozen=True)
class ImageFitOptions:
    """How an image fit renders and solves.

    - `mode`: `direct`, `direct+shadows` or `path` (`renderer.compare.paired.render_options`).
    - `spp`: camera samples per pixel of every evaluation; `seed`: their random numbers.
    - `max_depth`: mode `path`'s longest path (Mitsuba's meaning).
    - `loss`: `rel`, `log` or `l2` (`renderer.inverse.problem`).
    - `max_steps`: Levenberg-Marquardt's step limit per round; `rounds`: most solves, each
      with BRDF sampling drawn from the previous one's optimum (the first from the start),
      ended early once no parameter moved by more than its uncertainty.
    - `check_spp` (default `4 · spp`), `check_batches`: the check at fresh seeds.
    - `chunk_samples`: camera samples per band and pass, shared by the `P + 1` values of
      forward mode (bounds memory).
    """

    mode: str = "direct+shadows"
    spp: int = 16
    seed: int = 0
    max_depth: int = 3
    loss: str = "rel"
    max_steps: int = 50
    rounds: int = 3
    check_spp: int | None = None
    check_batches: int = 4
    chunk_samples: int = CHUNK_SAMPLES

    def __post_init__(self):
        if self.mode not in FIT_MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {', '.join(FIT_MODES)}")
        if self.loss not in IMAGE_LOSSES:
            raise ValueError(f"loss {self.loss!r} is not one of {', '.join(IMAGE_LOSSES)}")
        for name in ("spp", "max_steps", "rounds", "chunk_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if self.check_batches < 3:
            raise ValueError(f"check_batches must be at least 3 (the error's uncertainty comes "
                             f"from them), got {self.check_batches}")
        if self.check_spp is not None and self.check_spp < 1:
            raise ValueError(f"check_spp must be a positive integer, got {self.check_spp}")
        if self.check_spp is not None and self.check_spp % self.spp:
            raise ValueError(f"check_spp = {self.check_spp} must be a multiple of spp = "
                             f"{self.spp}")

    @property
    def spp_check(self) -> int:
        """Samples per pixel of each check batch."""
        return self.check_spp or 4 * self.spp

    def render(self, width: int, height: int, *, spp: int, seed: int, chunk_samples: int):
        """The `RenderOptions` of one render of this fit."""
        options = render_options(self.mode, width=width, height=height, spp=spp, seed=seed,
                                 max_depth=self.max_depth)
        return dataclasses.replace(options, chunk_samples=chunk_samples)


@dataclasses.dataclass(frozen=True)
class CheckRender:
    """The fitted scene at fresh seeds: the mean `image` of `batches` renders of `spp`
    samples each, its `error` against the target (`RelativeError`, inside the mask) and its
    image `losses`."""

    image: np.ndarray
    spp: int
    batches: int
    error: RelativeError
    losses: dict[str, float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ImageFit:
    """What `fit_image` found (module docstring).

    - `results`: a `FitResult` per material path, in the order named.
    - `lights`: per scaled light path, `{"scale": s, "uncertainty": σ}`.
    - `scene`: the scene with the fitted models and light scales.
    - `image`: the fitted scene rendered with the solve's random numbers; `weight (H, W)`:
      the pixel weights the fit used (mask and valid target pixels).
    - `losses`: the image losses of `image`; `check`: the `CheckRender` at fresh seeds.
    - `steps`, `termination`, `compile_s`, `run_s`: the solve (`status` is the
      termination's name); `trajectory`: `(seconds, y, Σr²)` of each accepted point;
      `unknowns`, `options`: what was fitted, and how.
    - `chunk_samples`: the camera samples per chunk of the fit's renders (`render` with it
      cuts the image as the solve did, and reuses one compiled kernel).
    """

    results: dict[str, FitResult]
    lights: dict[str, dict[str, float]]
    scene: Scene
    image: np.ndarray
    weight: np.ndarray
    losses: dict[str, float]
    check: CheckRender
    steps: int
    termination: Termination
    compile_s: float
    run_s: float
    trajectory: list[tuple[float, np.ndarray, float]]
    unknowns: Unknowns
    options: ImageFitOptions
    chunk_samples: int

    @property
    def status(self) -> str:
        """The termination's name (`fitting.termination.Termination`), as `FitResult.status`."""
        return self.termination.name


class SolveOutput(NamedTuple):
    """What the compiled solve program returns (a pytree of arrays): the unconstrained
    point `y`, its `natural` parameters (clipped to their domains), the solver's `steps` and
    termination `code`, the final `cost` `Σ r²`, the one-sigma `sigma` of each natural
    parameter and the rank of the joint Jacobian."""

    y: jax.Array
    natural: jax.Array
    steps: jax.Array
    code: jax.Array
    cost: jax.Array
    sigma: jax.Array
    rank: jax.Array


@dataclasses.dataclass(frozen=True, kw_only=True)
class _JointSolve:
    """What every material's `FitResult` of one joint solve shares."""

    steps: int
    termination: Termination
    compile_s: float
    run_s: float
    rank: int
    unknowns: int
    materials: int


class _Evaluations:
    """The host side of the evaluation callback: sums each evaluation's `Σ r²` over its
    bands, keeps the accepted points, calls `progress` once per evaluation."""

    def __init__(self, bands: int, progress: Callable[[], None] | None):
        self.bands, self.progress = bands, progress
        self.start = time.perf_counter()
        self.accepted: list[tuple[float, np.ndarray, float]] = []
        self._cost = 0.0
        self._fresh = True

    def new_round(self):
        """A solve with a new proposal begins: its objective is another function, so its
        first evaluation is accepted whatever its value."""
        self._fresh = True

    def band(self, index, y, cost):
        if int(index) == 0:
            self._cost = 0.0
        self._cost += float(cost)
        if int(index) == self.bands - 1:
            if self._fresh or self._cost < self.accepted[-1][2]:
                self.accepted.append((time.perf_counter() - self.start, np.array(y),
                                      self._cost))
                self._fresh = False
            if self.progress is not None:
                self.progress()


_ACTIVE: list[_Evaluations] = []


def _band_evaluated(index, y, cost):
    """`jax.debug.callback` target: forwards to the solve running now (if any)."""
    if _ACTIVE:
        _ACTIVE[-1].band(index, y, cost)


def _make_solve(problem: ImageObjective, max_steps: int):
    """The solve program `(dyn, y0, bands) -> SolveOutput` (the proposal is `y0`)."""
    unknowns = problem.unknowns

    def run(dyn, y0, bands):
        def fn(y, band):
            r = problem.residuals(dyn, y, y0, band)
            jax.debug.callback(_band_evaluated, band.index, y, r @ r)
            return r

        solver = LevenbergMarquardt(max_steps=max_steps, tau=INITIAL_DAMPING)
        y, steps, code, normal = least_squares(fn, solver, y0, bands)
        _, slope = jax.jvp(unknowns.natural, (y,), (jnp.ones_like(y),))  # a diagonal map
        sigma, rank = uncertainty(normal, 3.0 * jnp.sum(bands.weight > 0), slope)
        return SolveOutput(y=y, natural=unknowns.clipped_natural(y), steps=steps, code=code,
                           cost=normal.cost, sigma=sigma, rank=rank)

    return jax.jit(run)


# the image solves, by problem signature and step limit: render kernels, compiled with the
# render kind's XLA options (`common.compiler_options`)
_SOLVES = AotCache(kernel="render")


def _compiled_solve(problem: ImageObjective, max_steps: int, y0):
    """The compiled solve of `problem` (kept per process) and its compile seconds now."""
    return _SOLVES.compiled((problem.signature(), max_steps),
                            lambda: _make_solve(problem, max_steps), problem.dyn, y0,
                            problem.bands)


def check_renders(scenes: Sequence[Scene], target: Target, weight, options: ImageFitOptions,
                  *, chunk_samples: int, tree=None, runner: Runner | None = None,
                  labels: Sequence[str] = ()) -> list[CheckRender | str]:
    """The check (`check_render`) of each of `scenes` (one geometry: `tree` serves all), every batch of every scene a unit of work of `runner` (default: this
    process), run together. A scene whose batches fail gives their errors (a string,
    named by its `labels` entry) in its place."""
    from renderer.compare import units

    runner = runner or Runner()
    width, height = target.width, target.height
    jobs, geometries = [], {}  # geometries: by id, as the scenes of one fit share theirs
    for k, scene in enumerate(scenes):
        if id(scene.geometry) not in geometries:
            geometries[id(scene.geometry)] = units.geometry_key(scene)
            if tree is not None:
                units.remember(geometries[id(scene.geometry)], tree)
        geometry = geometries[id(scene.geometry)]
        shared = units.scene_input(scene, geometry=geometry)
        name = labels[k] if k < len(labels) else f"check {k}"
        jobs.append([units.unit_for(
            shared, geometry, {}, options.render(width, height, spp=options.spp_check,
                                       seed=options.seed + CHECK_SEED_STRIDE * (b + 1),
                                       chunk_samples=chunk_samples), f"{name}, batch {b}")
            for b in range(options.check_batches)])
    outcomes = iter(runner.run([u for batch in jobs for u in batch], desc="check renders"))
    found = []
    for batch in jobs:
        done = [next(outcomes) for _ in batch]
        failed = [f"{o.unit.label}: {o.error}" for o in done if not o.ok]
        found.append("; ".join(failed) if failed else
                     _scored(np.stack([o.value["image"] for o in done]), target, weight,
                             options))
    return found


def check_render(scene: Scene, target: Target, weight, options: ImageFitOptions, *,
                 chunk_samples: int, tree=None, runner: Runner | None = None) -> CheckRender:
    """Render `scene` at the fit's fresh seeds (module docstring) and score it against
    `target` inside the pixels of positive `weight`; the batches are units of work of
    `runner` (default: this process). `RuntimeError` when one fails."""
    (check,) = check_renders([scene], target, weight, options, chunk_samples=chunk_samples,
                             tree=tree, runner=runner, labels=["check render"])
    if isinstance(check, str):
        raise RuntimeError(check)
    return check


def _scored(batches: np.ndarray, target: Target, weight, options: ImageFitOptions):
    mask = np.asarray(weight) > 0
    mean = batches.mean(axis=0)
    return CheckRender(mean, options.spp_check, options.check_batches,
                       relative_error_to(batches, target.image, mask),
                       image_losses(mean, target.image, weight))


def fit_image(
    scene: Scene,
    target: Target,
    materials: Sequence[str],
    models: Sequence[str],
    *,
    lights: Sequence[str] = (),
    mask=None,
    options: ImageFitOptions = ImageFitOptions(),
    init: Mapping[str, Mapping] | None = None,
    tree=None,
    progress: Callable[[], None] | None = None,
    runner: Runner | None = None,
) -> ImageFit:
    """Fit the parameters of `materials` (and the intensity scales of `lights`) so that the
    scene's render matches `target`.

    **Arguments:**

    - `scene`: the loaded scene (geometry, camera, lights, the other materials).
    - `target`: a `renderer.inverse.targets.Target` of the camera's aspect.
    - `materials`: material prim paths; `models`: one registry model name for all, or one
      per material (`renderer.inverse.problem.Unknowns.of` checks them).
    - `lights`: light prim paths whose intensity scale is fitted too.
    - `mask`: optional pixel weights or booleans `(H, W)` (`renderer.inverse.targets`);
      pixels the target marks invalid (clipped) are left out as well.
    - `options`: `ImageFitOptions`; `init`: starting values per material (natural
      parameters by name; default the models' defaults).
    - `tree`: the scene's ray structure, to reuse.
    - `progress`: called once per evaluation of the objective.
    - `runner`: where the check's render batches run (`common.units.Runner`; default: this
      process). The solve itself is one joint program and runs here.

    **Returns:** an `ImageFit`.

    **Raises:** `ValueError` for bad unknowns, a mask of another size or one that leaves
    no pixel.
    """
    unknowns = Unknowns.of(scene, materials, models, lights)
    weight = target.valid.astype(np.float32)
    if mask is not None:
        mask = np.asarray(mask, np.float32)
        if mask.shape != weight.shape:
            raise ValueError(f"the mask is {mask.shape[1]}×{mask.shape[0]} pixels, the target "
                             f"{target.width}×{target.height}")
        weight = weight * mask
    if not np.any(weight > 0):
        raise ValueError("the mask and the target's valid pixels leave no pixel to fit")
    y0 = unknowns.initial(init)
    if tree is None:
        tree = jax.block_until_ready(trace.build(scene.geometry))
    render_opts = options.render(target.width, target.height, spp=options.spp,
                                 seed=options.seed, chunk_samples=options.chunk_samples)
    problem = ImageObjective.build(scene, unknowns, target.image, weight, options=render_opts,
                                   loss=options.loss, y0=y0, tree=tree)
    solve, compile_s = _compiled_solve(problem, options.max_steps, y0)
    log = _Evaluations(len(problem.bands.index), progress)
    _ACTIVE.append(log)
    steps, y = 0, y0
    try:
        start = time.perf_counter()
        for round_index in range(options.rounds):
            log.new_round()
            out = SolveOutput(*map(np.asarray, solve(problem.dyn, y, problem.bands)))
            steps += int(out.steps)
            moved = np.abs(out.natural - np.asarray(unknowns.clipped_natural(jnp.asarray(y))))
            y = out.y
            stuck = unknowns.saturated(y)
            if round_index + 1 < options.rounds and stuck.any():
                y = np.where(stuck, y0, y)  # back to the start, as the sample fits rescue them
            elif not np.any(moved > out.sigma):  # every parameter within its uncertainty
                break
        run_s = time.perf_counter() - start
    finally:
        _ACTIVE.remove(log)
    # the chunk budget of one band and pass, so that `render` cuts the image as the solve did
    budget = problem.rows * problem.width * problem.samples
    joint = _JointSolve(steps=steps, termination=Termination(int(out.code)),
                        compile_s=compile_s, run_s=run_s, rank=int(out.rank),
                        unknowns=unknowns.size, materials=len(unknowns.names))
    blocks = unknowns.blocks()
    results = {name: _result(name, param, out, block, joint=joint, weight=weight,
                             target=target, loss=options.loss)
               for name, param, block in zip(unknowns.names, unknowns.params, blocks,
                                             strict=False)}
    scales = out.natural[blocks[-1]]
    fitted = with_unknowns(scene, unknowns, [r.brdf() for r in results.values()], scales)
    image = render(fitted, options.render(target.width, target.height, spp=options.spp,
                                          seed=options.seed, chunk_samples=budget),
                   tree=tree).image
    losses = image_losses(image, target.image, weight)
    for result in results.values():
        result.losses = dict(losses)
    check = check_render(fitted, target, weight, options, chunk_samples=budget, tree=tree,
                         runner=runner)
    lights_out = {light.path: {"scale": float(s), "uncertainty": float(u)} for light, s, u in
                  zip(unknowns.lights, scales, out.sigma[blocks[-1]], strict=True)}
    return ImageFit(results=results, lights=lights_out, scene=fitted, image=image,
                    weight=weight, losses=losses, check=check, steps=steps,
                    termination=joint.termination, compile_s=compile_s, run_s=run_s,
                    trajectory=log.accepted, unknowns=unknowns, options=options,
                    chunk_samples=budget)


def _result(name: str, param, out: SolveOutput, block, *, joint: _JointSolve, weight,
            target: Target, loss: str) -> FitResult:
    """The `FitResult` of one material's `block` of the joint solve's output `out`."""
    sigma = out.sigma[block]
    flags = []
    undetermined = [label for label, s in zip(param.names(), sigma, strict=True)
                    if not np.isfinite(s)]
    if undetermined:
        flags.append(f"underdetermined: the image does not determine {', '.join(undetermined)}"
                     f" (joint Jacobian rank {joint.rank} < {joint.unknowns} unknowns)")
    return FitResult(
        model=param.spec.name,
        params={k: v.tolist() for k, v in param.split(out.natural[block]).items()},
        losses={},
        loss=loss,
        solver="lm",
        iterations=joint.steps,
        status=joint.termination.name,
        converged=joint.termination.converged,
        time_compile=joint.compile_s,
        time_run=joint.run_s / joint.materials,
        on_bound=param.on_bound(out.y[block]),
        uncertainty={k: v.tolist() for k, v in param.split(sigma).items()},
        flags=flags,
        num_samples=int(np.count_nonzero(np.asarray(weight) > 0)),
        starts=1,
        batch_size=joint.materials,
        source=f"{target.source}: {name}",
    )
