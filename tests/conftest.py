"""Shared test set-up: JAX's persistent compilation cache (so reruns skip compiles), XLA's
quick backend for the tests' kernels, helpers for random directions in the local frame
(normal = +z), and the text of MaterialX documents (`mtlx_document`, `mtlx_material`).

**Quick compiles.** The tests' kernels are small (images of a few hundred pixels, a few
thousand samples), so compiling them costs far more than running them. The tests compile
with LLVM's optimisation off (`--xla_backend_optimization_level=0
--xla_llvm_disable_expensive_passes=true`, appended to any `XLA_FLAGS` already set, before
JAX starts its backend): the Cornell box's `path` and `direct` kernels compile in 0.55-0.6×
the time and render the same images to the bit; `tests/test_path.py` alone takes 113 s of
CPU against 138 s (render-bound tests gain little: their kernels run at about the same
speed). The commands and the benchmarks keep XLA's default optimisation.

**The quick subset.** Every test outside `QUICK_FILES` is marked `slow` (it compiles a
render kernel or a fit, or runs Mitsuba); `./run.sh test -m "not slow"` runs the rest, the
checks of files, options, samples, random numbers, solvers' bookkeeping and the benchmarks'
own machinery, in well under a minute. CI runs everything.
"""

from __future__ import annotations

import os
from pathlib import Path

QUICK_XLA_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {QUICK_XLA_FLAGS}".strip()

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import brdf

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

jax.config.update("jax_compilation_cache_dir", str(ROOT / ".cache" / "jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
os.environ.setdefault("TQDM_DISABLE", "1")


QUICK_FILES = frozenset({
    "test_aot_cache.py", "test_benchmarks.py", "test_camera.py", "test_dependencies.py",
    "test_formats.py", "test_lm.py", "test_progress.py", "test_rescue.py", "test_rng.py",
    "test_samples.py", "test_startup.py",
})
"""The test files of the quick subset (module docstring)."""


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name not in QUICK_FILES:
            item.add_marker(pytest.mark.slow)


def random_hemisphere(rng: np.random.Generator, n: int, grazing_fraction: float = 0.1):
    """`n` unit directions above the horizon (float64), a fraction of them grazing
    (cos θ in [1e-4, 1e-2])."""
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    k = int(n * grazing_fraction)
    if k:
        cos_t = 10 ** rng.uniform(-4, -2, size=k)
        phi = rng.uniform(0, 2 * np.pi, size=k)
        sin_t = np.sqrt(1 - cos_t**2)
        v[:k] = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=1)
    return v


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def shared_file(relative: str) -> Path:
    """A file of `../shared/data/`, or skip the test with the reason when it is absent."""
    path = SHARED_DATA / relative
    if not path.exists():
        pytest.skip(f"shared test data {path} is absent")
    return path


def mtlx_document(body: str, colorspace: str = "") -> str:
    """The text of a MaterialX 1.39 document holding the elements `body`, with the
    document's `colorspace` where one is given."""
    space = f' colorspace="{colorspace}"' if colorspace else ""
    return f'<?xml version="1.0"?>\n<materialx version="1.39"{space}>\n{body}\n</materialx>\n'


def mtlx_material(name: str, node: str, inputs: str, shader: str = "SR",
                  nodedef: str = "") -> str:
    """The elements of a MaterialX material: a surface shader `shader` of node `node` (and
    of nodedef `nodedef` where given) holding the elements `inputs`, and the
    `surfacematerial` `name` that uses it."""
    reference = f' nodedef="{nodedef}"' if nodedef else ""
    return (f'  <{node} name="{shader}" type="surfaceshader"{reference}>\n{inputs}\n'
            f'  </{node}>\n  <surfacematerial name="{name}" type="material">\n'
            f'    <input name="surfaceshader" type="surfaceshader" nodename="{shader}" />\n'
            '  </surfacematerial>')


# --------------------------------------------------------------------------------------
# BRDF test helpers: shared compiled functions and the catalogue of models under test
# --------------------------------------------------------------------------------------


@eqx.filter_jit
def eval_pdf(model, wi, wo):
    """`(model.eval(wi, wo), model.pdf(wi, wo))`, compiled once per model structure and shape."""
    return model.eval(wi, wo), model.pdf(wi, wo)


@eqx.filter_jit
def sample(model, wo, u):
    """`model.sample(wo, u) -> (wi, pdf, weight)`, compiled once per model structure and shape."""
    return model.sample(wo, u)


def cast_model(model, dtype):
    """`model` with every floating array field converted to `dtype` (e.g. for float64 tests)."""
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype) if eqx.is_inexact_array(x) else x, model
    )


def brdf_cases() -> dict:
    """Readable id -> zero-argument constructor of one model under test.

    Constructors (not models) so that a test builds its model inside its own dtype context.
    Covers every model class, both forms of Phong and Blinn-Phong, both Smith forms, every
    Fresnel term, isotropic and anisotropic, smooth and rough, and a sum.
    """
    return {
        "lambert": lambda: brdf.Lambertian([0.8, 0.5, 0.2]),
        "phong-n10": lambda: brdf.Phong([0.9, 0.6, 0.3], 10.0),
        "phong-n1000": lambda: brdf.Phong([0.9, 0.6, 0.3], 1000.0),
        "phong-classic-n10": lambda: brdf.Phong([0.9, 0.6, 0.3], 10.0, normalized=False),
        "blinn-phong-n10": lambda: brdf.BlinnPhong([0.9, 0.6, 0.3], 10.0),
        "blinn-phong-n1000": lambda: brdf.BlinnPhong([0.9, 0.6, 0.3], 1000.0),
        "blinn-phong-classic-n10": lambda: brdf.BlinnPhong(
            [0.9, 0.6, 0.3], 10.0, normalized=False
        ),
        "ggx-a0.05": lambda: brdf.GGX(0.05),
        "ggx-a0.5-schlick": lambda: brdf.GGX(0.5, fresnel=brdf.Schlick([0.9, 0.6, 0.3])),
        "ggx-aniso-conductor": lambda: brdf.GGX(
            0.05, 0.5, fresnel=brdf.Conductor([0.2, 0.9, 1.5], [3.0, 2.5, 1.0])
        ),
        "ggx-a0.3-dielectric-hc": lambda: brdf.GGX(
            0.3, fresnel=brdf.Dielectric(1.5), masking="height-correlated"
        ),
        "beckmann-a0.05": lambda: brdf.Beckmann(0.05),
        "beckmann-a0.5-schlick": lambda: brdf.Beckmann(0.5, fresnel=brdf.Schlick([0.9, 0.6, 0.3])),
        "beckmann-aniso-hc": lambda: brdf.Beckmann(0.5, 0.05, masking="height-correlated"),
        "ggx+lambert": lambda: brdf.Sum(
            brdf.Lambertian([0.5, 0.3, 0.2]),
            brdf.GGX(0.2, fresnel=brdf.Schlick([0.04, 0.04, 0.04])),
        ),
    }


def rel_mse(test, reference):
    """The relative MSE (`renderer.statistics.metrics.rel_mse`) with the absolute `ε = 1e-2`
    that the renderer-against-Mitsuba limits of the tests were set with (their images have
    mean values of order 0.1 to 1; the metric's own default scales `ε` with the image)."""
    from renderer.statistics import metrics

    return metrics.rel_mse(test, reference, epsilon=metrics.REL_MSE_EPS)


def digests(paths) -> dict[str, str]:
    """The SHA-256 of each existing file of `paths` (and of each file below a directory), by
    path: taken before and after a command, they show that no input changed."""
    import hashlib

    found = {}
    for path in map(Path, paths):
        for f in sorted(path.rglob("*")) if path.is_dir() else [path]:
            if f.is_file():
                found[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return found


def plain_output(result) -> str:
    """A CLI result's output as one line, without the boxes typer draws around errors (their
    line breaks depend on the terminal width and the paths' lengths)."""
    import re

    return " ".join(re.sub("[│╭╮╰╯─]", " ", result.output).split())


def says(result, *texts: str) -> bool:
    """Whether a CLI result's output holds every one of `texts`, ignoring white space and
    typer's boxes (which break long paths across lines wherever the width ends)."""
    import re

    squash = lambda text: re.sub(r"[\s│╭╮╰╯─]", "", text)  # noqa: E731
    output = squash(result.output)
    return all(squash(text) in output for text in texts)
