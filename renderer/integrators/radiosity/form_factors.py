"""Form factors from patch points to patches: the closed form of Lambert's contour integral
times a visibility fraction from a few shadow rays, computed a batch of shooters at a time.

The form factor from a point `x` with unit normal `n` to a planar polygon wholly in front of
it is exact in closed form (Lambert; Baum, Rushmeier & Winget 1989):

    F(x → j) = (1/2π) |Σ_k γ_k n · û_k|

with `γ_k` the angle that edge `k` subtends at `x` and `û_k` the unit normal of the plane
through `x` and that edge. A triangle partly behind `x`'s tangent plane is first clipped to
the half-space in front of it (Sutherland-Hodgman), so the formula stays exact where patches
meet at a corner. What is between them is not known in closed form: the visibility fraction
`V` is the share of shadow rays from `x` to points of `j` that nothing blocks, so the noise
of `F(x → j) V` comes from visibility alone, and only where something is in the way.

**Rays per pair.** A pair whose shooter emits (the direct light's shadows), or whose closed
form is at least `fine / P` (`P` shooters; `fine` times the mean share `1 / P` of a patch),
gets `rays` rays, one jittered point per cell of the
`√rays × √rays` barycentric grid of `j`; every other pair one ray to a uniform point of `j`.
The error that visibility adds to a receiver's gathered light is `Σ_j F_j (V̂_j - V_j)`,
of variance `Σ_j F_j² V_j (1 - V_j) / n_j`, so rays go where `F` is large: on
`cornell-glossy` and the Cornell box the pairs at or above `2 / P` are 12-16 % of them and
hold 97-98 % of `Σ F²`, so the rule traces 34-37 % of the rays of `rays` for every pair, at
1.07-1.09 times that bound on the variance (`docs/benchmarks.md`). The rule depends on the pair alone, so the factors do not depend on
how the shooters are batched.

**Receivers and shooters** (`FormFactorColumns`). The receiving point of patch `i` is its
centroid, so `F[i, j] ≈ F(centroid_i → j)` approximates the patch-to-patch factor `F_ij` by
the midpoint rule; only patches that reflect receive. A shooting pass asks for the columns of
its shooters; those not computed yet are computed in **one batched query**:

1. the pairs that can exchange light at all (the receiver's centroid in front of the
   shooter's plane, a shooter corner in front of the receiver's plane) are kept;
2. their closed forms (`renderer.integrators.radiosity.kernels`: compiled loops, float64);
3. all their shadow rays (made by the same loops, as many per pair as its closed form
   earns), lifted off both surfaces by `1e-4` of
   the scene's diagonal and limited to the open segment between them, in one call of
   `renderer.trace.occluded`
   (Embree on the CPU; emitter shapes of `renderer.lights` block them too), padded to a
   multiple of `RAYS_PER_BLOCK` so that one compiled kernel serves every query.

A batch that the pass does not fill is filled with columns not computed yet, so no ray is
traced twice. The loops and the arithmetic run on the host CPU; only the ray engine may run
elsewhere.
"""

from __future__ import annotations

import math
import time

import jax
import numpy as np

from common.aot_cache import AotCache
from renderer import lights as lights_mod
from renderer import trace
from renderer.integrators.radiosity import kernels
from renderer.integrators.radiosity.patches import LightPolygons, Patches, _grid_template
from renderer.lights import LightSet

DEFAULT_RAYS = 4
"""Shadow rays per receiver and shooter of a large form factor (a square)."""
FINE_FORM_FACTOR = 2.0
"""Pairs of closed form at least this over the shooter count get `rays` rays, the others
one (module docstring)."""
RAYS_PER_QUERY = 1 << 21
"""Most shadow rays of one batched query (its live receiver-shooter pairs × rays): bounds
its memory; the shooter batch is sized for it."""
RAYS_PER_BLOCK = 1 << 18
"""Rays per block of the compiled visibility kernel (a query pads to a whole number)."""
LIFT = 1e-4
"""Offset of ray end points from their surfaces, as a fraction of the scene's diagonal."""
T_EPS = 1e-4
"""Fraction of each segment left out at each end."""
PLANE_EPS = 1e-6
"""Heights above a plane below this fraction of the scene's diagonal count as in it (float32
corners and normals are that far from exact)."""


def strata(samples: int) -> np.ndarray:
    """Barycentric corners `(S, 3, 3)` of the `S = m²` sub-triangles of the regular grid."""
    m = math.isqrt(samples) if samples >= 1 else 0
    if m * m != samples or m < 1:
        raise ValueError(f"radiosity samples per patch must be a square (1, 4, 9, ...), "
                         f"got {samples}")
    grid, tris = _grid_template(m)
    weights = np.stack([m - grid[:, 0] - grid[:, 1], grid[:, 0], grid[:, 1]], axis=1) / m
    return weights[tris].astype(np.float32)


def blocked(tree, lights: LightSet | None, origin, direction, tmax):
    """Whether a triangle or an emitter shape of `lights` blocks each segment `(0, tmax)` of
    the unit `direction` (traceable)."""
    hit = trace.occluded(tree, origin, direction, tmax=tmax, tmin=0.0)
    if lights is None:
        return hit
    return hit | lights_mod.occluded(lights, origin, direction, tmax)


_KERNELS = AotCache("lookup")


def trace_free(tree, lights: LightSet | None, origin, direction, tmax) -> tuple[np.ndarray, float]:
    """Whether nothing blocks each segment `(0, tmax)` of the rays `origin, direction
    (N, 3)` (float32), traced in blocks of `RAYS_PER_BLOCK` by one compiled kernel (the
    last block padded with empty segments); and the seconds its compile took now (0 when
    compiled before in this process)."""
    n = origin.shape[0]
    if n == 0:
        return np.zeros(0, bool), 0.0
    padded = -(-n // RAYS_PER_BLOCK) * RAYS_PER_BLOCK
    origin, direction = (np.pad(a, ((0, padded - n), (0, 0))) for a in (origin, direction))
    tmax = np.pad(tmax, (0, padded - n))
    block = slice(0, RAYS_PER_BLOCK)
    args = (tree, lights, origin[block], direction[block], tmax[block])
    fn, seconds = _KERNELS.compiled(("radiosity visibility", AotCache.signature(args)),
                                    lambda: jax.jit(blocked), *args)
    hits = [fn(tree, lights, *(jax.device_put(a[b:b + RAYS_PER_BLOCK])
                               for a in (origin, direction, tmax)))
            for b in range(0, padded, RAYS_PER_BLOCK)]
    return ~np.concatenate([np.asarray(h) for h in hits])[:n], seconds


class FormFactorColumns:
    """The form factors `F[i, j]` from each receiving patch `i` to each patch `j`, computed
    a batch of columns `j` at a time when a pass first asks for them (module docstring), and
    kept (`(receivers, P)` float32).

    **Arguments:**

    - `tree`: `renderer.trace.build` over the scene's triangles (the occluders).
    - `patches`: from `make_patches`; those that reflect receive, all shoot.
    - `lights`: the scene's `LightSet`, whose emitter shapes occlude too (default: none).
    - `polygons`: `light_polygons`, which shoot too, as shooters `P .. P + E - 1`.
    - `rays`: shadow rays per receiver and shooter of a large form factor (a square).
    - `fine`: pairs of closed form at least `fine / P` get `rays` rays, the others one
      (module docstring; 0: every pair `rays`).
    - `seed`: of the shadow rays' end points.
    - `batch`: shooters per query (default: `RAYS_PER_QUERY` rays if half the pairs live).

    **Attributes:** `receivers (R,)` patch numbers; the shooters' `shooter_corners`,
    `shooter_normal`, `shooter_area`, `shooter_emission` (patches, then light polygons);
    `computed` bool per shooter; `queries`, `rays_traced`, `fine_pairs` (the pairs given
    `rays` rays), `compile_s` and `query_s`
    (seconds of the visibility kernel's compile and of the queries).
    """

    def __init__(self, tree, patches: Patches, *, lights: LightSet | None = None,
                 polygons: LightPolygons | None = None, rays: int = DEFAULT_RAYS,
                 fine: float = FINE_FORM_FACTOR, seed: int = 0, batch: int | None = None):
        self.cells = strata(rays)  # a square, or a clear error now
        self.patches, self.tree, self.lights, self.rays = patches, tree, lights, rays
        self.polygons = LightPolygons.none() if polygons is None else polygons
        self.receivers = np.flatnonzero(patches.reflectance.max(axis=1) > 0)
        q = self.polygons
        self.shooter_corners = np.concatenate([patches.corners, q.corners])
        self.shooter_normal = np.concatenate([patches.normal, q.normal])
        self.shooter_area = np.concatenate([patches.area, q.area])
        self.shooter_emission = np.concatenate([patches.emission, q.emission])
        p, r = self.shooter_area.size, self.receivers.size
        self.batch = batch or max(1, min(p, 2 * RAYS_PER_QUERY // max(r * rays, 1)))
        self.fine = fine / p
        self._emits = self.shooter_emission.max(axis=1) > 0
        self.values = np.zeros((r, p), np.float32)
        self.computed = np.zeros(p, bool)
        self.queries = self.rays_traced = self.fine_pairs = 0
        self.compile_s = self.query_s = 0.0
        self._seed = seed
        self._lift = LIFT * patches.scale
        self._centroid = patches.corners[self.receivers].mean(axis=1).astype(np.float64)
        self._normal = patches.normal[self.receivers].astype(np.float64)
        self._eps = PLANE_EPS * patches.scale

    def __call__(self, shooters: np.ndarray) -> np.ndarray:
        """`F (R, len(shooters))`: the columns of `shooters` (at most `batch` new ones),
        computed in one query if any is new."""
        shooters = np.asarray(shooters, np.int64)
        missing = np.unique(shooters[~self.computed[shooters]])
        if missing.size:
            if missing.size > self.batch:
                raise ValueError(f"{missing.size} new shooters in one pass; a query holds "
                                 f"{self.batch}")
            spare = np.flatnonzero(~self.computed)
            spare = spare[~np.isin(spare, missing)][: self.batch - missing.size]
            self._query(np.concatenate([missing, spare]))
        return self.values[:, shooters]

    def _query(self, shooters: np.ndarray) -> None:
        start_time = time.perf_counter()
        corners = self.shooter_corners[shooters].astype(np.float64)
        normal = self.shooter_normal[shooters].astype(np.float64)
        closed = kernels.closed_forms(self._centroid, self._normal, corners, normal,
                                      self._eps)
        recv, shot = np.nonzero(closed > 0)
        factor = closed[recv, shot]
        fine = (factor >= self.fine) | self._emits[shooters][shot]
        counts = np.where(fine, self.rays, 1)
        first = np.concatenate([[0], np.cumsum(counts)])
        count = int(first[-1])
        origin, direction = np.empty((count, 3), np.float32), np.empty((count, 3), np.float32)
        tmax = np.empty(count, np.float32)
        kernels.segments(self._centroid, self._normal, corners, normal, recv, shot, fine,
                         first[:-1], self.cells.astype(np.float64), self._lift, T_EPS,
                         self._seed * 1_000_003 + self.queries, origin, direction, tmax)
        free, seconds = trace_free(self.tree, self.lights, origin, direction, tmax)
        column = np.zeros((self.receivers.size, shooters.size), np.float32)
        if count:
            visible = np.add.reduceat(free.astype(np.float32), first[:-1]) / counts
            column[recv, shot] = factor * visible
        self.values[:, shooters] = column
        self.computed[shooters] = True
        self.queries += 1
        self.rays_traced += count
        self.fine_pairs += int(fine.sum())
        self.compile_s += seconds
        self.query_s += time.perf_counter() - start_time - seconds


def form_factor_matrix(columns: FormFactorColumns) -> np.ndarray:
    """Every column of `columns`, computed (one query per `batch` shooters): `F (P, P + E)`
    float32 (patches, then light polygons), rows of patches that do not reflect 0 (they
    receive nothing)."""
    p, shooters = columns.patches.count, columns.shooter_area.size
    for start in range(0, shooters, columns.batch):
        columns(np.arange(start, min(start + columns.batch, shooters)))
    f = np.zeros((p, shooters), np.float32)
    f[columns.receivers] = columns.values
    return f
