"""XLA compiler options for the project's ahead-of-time compiled kernels (the renderer's
render kernel, the fitting solves).

On a CPU backend, `xla_cpu_prefer_vector_width = 512` lets LLVM use 512-bit vectors where
the CPU has them (XLA's default is 256); where it has none, LLVM splits them into the widths
it has. Measured on the project's AVX-512 2-core machine, interleaved runs, same results:
mode `path` on the Cornell box (256 × 256, 1 spp, 8192 lanes) 0.64 → 0.70 M samples/s;
a 20,000-sample GGX fit (`benchmarks/bench_fit.py` (a)), three interleaved pairs of medians of
7: 13.3, 8.4, 8.7 → 10.4, 7.6, 8.6 ms.

`compiler_options(loop_emitters=True)` adds `xla_cpu_use_fusion_emitters = False`: XLA:CPU's
older loop emitters, which compile the fitting solves about twice as fast (the 64-set GGX
group solve of `benchmarks/bench_fit.py`: 1.48 → 0.77-0.89 s) and run them as fast or
faster (7.5 → 6.1-7.3 ms per fit). The path tracer runs 40 % slower with them (0.73 → 0.43 M
samples/s on the Cornell box), so the renderer keeps the default.

```python
compiled = jax.jit(f).lower(*args).compile(compiler_options())
```
"""

from __future__ import annotations

import jax

CPU_COMPILER_OPTIONS = {"xla_cpu_prefer_vector_width": 512}
CPU_LOOP_EMITTERS = {"xla_cpu_use_fusion_emitters": False}


def compiler_options(loop_emitters: bool = False) -> dict | None:
    """The options for the default backend: `CPU_COMPILER_OPTIONS` on a CPU (with
    `CPU_LOOP_EMITTERS` when `loop_emitters`), none elsewhere."""
    if jax.default_backend() != "cpu":
        return None
    return {**CPU_COMPILER_OPTIONS, **(CPU_LOOP_EMITTERS if loop_emitters else {})}
