"""XLA compiler options for the project's ahead-of-time compiled kernels: the renderer's
render kernel (`"render"`, or `"lookup"` for mode `radiosity`) and the fitting solves
(`"fit"`), on a CPU backend (other
backends get XLA's defaults).

- both: `xla_cpu_prefer_vector_width = 512` lets LLVM use 512-bit vectors where the CPU has
  them (XLA's default is 256; where it has none, LLVM splits them).
- `"render"`: `xla_cpu_experimental_ynn_fusion_type = ""` keeps reductions in XLA's own
  fused loops: the path tracer's reductions run over a vector's 3 components or a few dozen
  triangles, too short for a library call to pay off.
- `"fit"`: `xla_cpu_use_fusion_emitters = False`, XLA:CPU's older loop emitters, compile the
  fitting solves about twice as fast and run them as fast (the renderer would run slower
  with them, so it keeps the default); the solves keep YNNPACK's reductions, which are long
  there (sums over thousands of samples).
- `"lookup"`: render kernels whose shading is a table lookup (mode `radiosity`), where the
  compile, not the run, is most of a render: the older loop emitters as for `"fit"` (the
  radiosity kernel of a 96 × 96 × 16 spp image compiles in 2.0 s of CPU instead of 3.3 s).
- `"lookup_short"`: a `"lookup"` kernel for few samples, whose run is short against its
  compile: also `xla_backend_optimization_level = 0`, LLVM's optimisation off. The radiosity
  kernel of a 96 × 96 × 16 spp image (147,456 samples) compiles in 0.33 s instead of 1.3 s
  and runs in 0.20 s instead of 0.06 s (the same image); a 16 × 16 × 4096 spp one runs in
  3.0 s, so it pays below about a quarter of a million samples
  (`renderer.rendering.SHORT_LOOKUP_SAMPLES`).

The measurements behind each choice are in `docs/benchmarks.md` ("Compiler options").

```python
compiled = jax.jit(f).lower(*args).compile(compiler_options("fit"))
```
"""

from __future__ import annotations

import jax

CPU_COMPILER_OPTIONS = {
    "render": {"xla_cpu_prefer_vector_width": 512, "xla_cpu_experimental_ynn_fusion_type": ""},
    "fit": {"xla_cpu_prefer_vector_width": 512, "xla_cpu_use_fusion_emitters": False},
    "lookup": {"xla_cpu_prefer_vector_width": 512, "xla_cpu_use_fusion_emitters": False},
    "lookup_short": {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 0},
}


def compiler_options(kernel: str) -> dict | None:
    """The options for `kernel` (a key of `CPU_COMPILER_OPTIONS`) on the default backend: those of
    `CPU_COMPILER_OPTIONS` on a CPU, none elsewhere."""
    if kernel not in CPU_COMPILER_OPTIONS:
        raise ValueError(f"unknown kernel kind {kernel!r}; known: "
                         f"{', '.join(CPU_COMPILER_OPTIONS)}")
    return dict(CPU_COMPILER_OPTIONS[kernel]) if jax.default_backend() == "cpu" else None
