"""Shared test set-up: JAX's persistent compilation cache (so reruns skip compiles), and
helpers for random directions in the local frame (normal = +z)."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

jax.config.update("jax_compilation_cache_dir", str(ROOT / ".cache" / "jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
os.environ.setdefault("TQDM_DISABLE", "1")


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
