"""An in-process cache of ahead-of-time compiled JAX functions, one per key.

The fitting solves and the render kernel are lowered and compiled explicitly
(`jax.jit(f).lower(*args).compile(options)`), with the project's XLA options for their kernel
kind (`common.compiler_options`), so that the seconds a compile takes are measured apart
from the run and reported (`FitResult.time_compile`, `RenderResult.compile_s`). A cache holds
the compiled executables of one kernel kind for the life of the process; the key is the
caller's, and must name everything the compiled program depends on (model, shapes, static
options). JAX's persistent cache (`common.compilation_cache`) still serves a compile that
this cache has not seen, on disk.

```python
solves = AotCache("fit")
compiled, seconds = solves.compiled(("lsq", name, shape), lambda: jax.jit(f), x)
compiled(x)  # seconds: the compile's wall time now, 0.0 when the key was cached
```
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable

import jax

from common.compiler_options import CPU_COMPILER_OPTIONS, compiler_options


class AotCache:
    """Compiled functions of one kernel kind (`"fit"` or `"render"`), by key."""

    def __init__(self, kernel: str):
        if kernel not in CPU_COMPILER_OPTIONS:  # fail here, not at the first compile
            raise ValueError(f"unknown kernel kind {kernel!r}; known: "
                             f"{', '.join(CPU_COMPILER_OPTIONS)}")
        self.kernel = kernel
        self._compiled: dict[Hashable, object] = {}

    def compiled(self, key: Hashable, make: Callable, *args) -> tuple[object, float]:
        """The function that `make()` (a `jax.jit`-wrapped function) compiles for `args`
        (arrays or shape-dtype structs), and the seconds of its lowering and compile now
        (0.0 when `key` was compiled before: `make` is not called)."""
        if key in self._compiled:
            return self._compiled[key], 0.0
        start = time.perf_counter()
        compiled = make().lower(*args).compile(compiler_options(self.kernel))
        self._compiled[key] = compiled
        return compiled, time.perf_counter() - start

    @staticmethod
    def signature(args) -> tuple:
        """A key part naming what a compile of `args` (a pytree) depends on: its structure
        (static fields included) and each array leaf's shape and dtype (other leaves as they
        are)."""
        leaves, treedef = jax.tree.flatten(args)
        return treedef, tuple((x.shape, x.dtype) if hasattr(x, "shape") and hasattr(x, "dtype")
                              else x for x in leaves)

    def clear(self) -> None:
        """Forget every compiled function (the next call of each key compiles again)."""
        self._compiled.clear()

    def __len__(self) -> int:
        return len(self._compiled)
