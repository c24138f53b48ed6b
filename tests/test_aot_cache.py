"""`common.aot_cache.AotCache`: one compile per key, its seconds reported once, `clear`
compiles again, and the project's compiler options for the kernel kind."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from common.aot_cache import AotCache


def test_a_key_compiles_once_and_reports_its_seconds_once():
    cache = AotCache("fit")
    makes = []

    def make():
        makes.append(1)
        return jax.jit(lambda x: 2.0 * x + 1.0)

    x = jnp.arange(4.0)
    first, seconds = cache.compiled(("double", x.shape), make, x)
    again, cached_seconds = cache.compiled(("double", x.shape), make, x)
    assert seconds > 0.0 and cached_seconds == 0.0
    assert again is first and len(makes) == 1 and len(cache) == 1
    np.testing.assert_array_equal(first(x), 2.0 * np.arange(4.0) + 1.0)
    # another key is another program (here: another shape, which the first cannot take)
    y = jnp.arange(3.0)
    other, _ = cache.compiled(("double", y.shape), make, y)
    assert other is not first and len(makes) == 2
    with pytest.raises(TypeError):
        first(y)
    cache.clear()
    assert len(cache) == 0
    _, seconds = cache.compiled(("double", x.shape), make, x)
    assert seconds > 0.0 and len(makes) == 3


def test_the_kernel_kind_picks_the_compiler_options(monkeypatch):
    from common import aot_cache

    seen = []
    monkeypatch.setattr(aot_cache, "compiler_options",
                        lambda kind: seen.append(kind) or None)
    AotCache("render").compiled("k", lambda: jax.jit(jnp.sin), jnp.zeros(2))
    assert seen == ["render"]
    with pytest.raises(ValueError, match="unknown kernel kind 'gpu'"):
        AotCache("gpu")


def test_a_short_lookup_render_compiles_with_the_short_options():
    """A lookup kernel (mode `radiosity`) of at most `SHORT_LOOKUP_SAMPLES` camera samples
    compiles with LLVM's optimisation off; a longer one, or any other kernel, keeps its
    kind."""
    from types import SimpleNamespace

    from common.compiler_options import CPU_COMPILER_OPTIONS
    from renderer.rendering import SHORT_LOOKUP_SAMPLES, kernel_kind

    lookup, path = SimpleNamespace(kernel_kind="lookup"), SimpleNamespace(kernel_kind="render")
    assert kernel_kind(lookup, 96 * 96 * 16) == "lookup_short"
    assert kernel_kind(lookup, SHORT_LOOKUP_SAMPLES + 1) == "lookup"
    assert kernel_kind(path, 16) == "render"
    assert CPU_COMPILER_OPTIONS["lookup_short"]["xla_backend_optimization_level"] == 0
