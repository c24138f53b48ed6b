"""A bounding volume hierarchy over triangles: built in NumPy, traversed in JAX.

**Build: binned SAH, level-synchronous.** The tree is built top-down with the surface area
heuristic evaluated on `bins` centroid bins per axis (Wald 2007, "On fast construction of
SAH-based bounding volume hierarchies"), but breadth first: every node of one level is split
at once, with NumPy reductions over all primitives of the level (`np.minimum.at` into
`(node, bin)` slots, `np.minimum.reduceat` over the contiguous primitive range of each node,
a cumulative-sum partition). There is no Python loop over triangles or nodes; the loop runs
over the tree's levels (about `log2(T / leaf_size)` of them). Binned SAH was chosen over an
LBVH (Morton codes, Karras 2012) because both vectorise the same way in NumPy, while SAH
trees trace markedly faster on the uneven triangle distributions of real scenes (large
floor quads next to finely tessellated objects), and the renderer traces many more rays than
it builds trees. One million triangles build in a few seconds on two cores (see
`benchmarks/bench_raycast.py`); memory is `O(T)` (a few hundred bytes per triangle at peak).

A node becomes a leaf when it holds at most `leaf_size` triangles and the SAH prefers a leaf
(`C_tri · N <= C_node + C_tri · (A_L N_L + A_R N_R) / A`), or holds a single triangle.
Nodes whose centroids coincide on every axis are split at the median of their range.

**Layout (struct of arrays, grouped by access).** Nodes are numbered breadth first, root 0;
the two children of an internal node are adjacent. Each array is one gather per traversal
step, so that a step fetches what it needs from few cache lines (XLA's CPU backend pays per
gathered array, not per byte):

| field | shape | dtype | meaning |
| --- | --- | --- | --- |
| `root` | `(2, 3)` | float32 | the root's bounding box (lo, hi), world frame |
| `child` | `(N,)` | int32 | internal node: index of its first child (`>= 1`); leaf: `-1 - leaf index` |
| `boxes` | `(N, 2, 2, 3)` | float32 | internal node: (lo, hi) of each of its two children; leaves: 0 |
| `leaf_triangles` | `(L, leaf_size, 3, 3)` | float32 | each leaf's triangles (corner, xyz), padded with NaN (a NaN triangle is never hit) |
| `leaf_ids` | `(L, leaf_size)` | int32 | the caller's index of each stored triangle, `-1` for padding |
| `stack_size` | static int | | the tree depth: the traversal stack can never overflow |

**Traversal.** One ray per `vmap` lane, a `lax.while_loop` with a fixed-size stack of
`stack_size` node indices (a push happens at most once per tree level on the current path,
so the depth bounds the stack). Internal nodes test both children's boxes (slab test, with
the far distance enlarged by `1 + 2γ₃` as Ize 2013 prescribes for robust traversal), descend
into the nearer and push the farther with its entry distance, so that entries farther than
the current closest hit are skipped when popped. Leaves test their `leaf_size` slots at once.

**Triangle test: watertight** (Woop, Benthin & Wald 2013, "Watertight ray/triangle
intersection"), in float32, without the double-precision fallback for edge functions that
are exactly zero (those count as on the edge, so a ray through a shared edge or vertex hits at
least one of the triangles). Each edge function is evaluated on its endpoints in a canonical
order, so that the two triangles of a shared edge get exactly opposite values whatever the
compiler's floating-point contraction (see `_edge`). Barycentrics `(u, v)` weight `v1` and
`v2`: the hit point is `(1 - u - v) v0 + u v1 + v v2`. Both faces are hit (no culling).

```python
bvh = build(triangles)                        # (T, 3, 3) float32 vertices
hit = intersect(bvh, origins, directions, 1e-4, jnp.inf)
shadowed = occluded(bvh, points, to_light, distance * (1 - 1e-4))
```
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

LEAF_SIZE = 4
BINS = 16
COST_NODE = 1.0
COST_TRIANGLE = 1.0
_GAMMA3 = 3 * 2.0**-24 / (1 - 3 * 2.0**-24)
_FAR_SCALE = 1.0 + 2.0 * _GAMMA3
_TINY = 1e-30


class BVH(eqx.Module):
    """The flattened tree; see the module docstring for every field."""

    root: Float[Array, "2 3"]
    child: Int[Array, " N"]
    boxes: Float[Array, "N 2 2 3"]
    leaf_triangles: Float[Array, "L S 3 3"]
    leaf_ids: Int[Array, "L S"]
    stack_size: int = eqx.field(static=True)

    @property
    def leaf_size(self) -> int:
        return int(self.leaf_ids.shape[1])

    @property
    def num_nodes(self) -> int:
        return int(self.child.shape[0])

    @property
    def num_triangles(self) -> int:
        return int(jnp.sum(self.leaf_ids >= 0))


class Hit(NamedTuple):
    """Closest hits, one entry per ray.

    - `t`: ray parameter of the hit (distance in units of `|direction|`), `inf` on a miss.
    - `triangle`: the caller's triangle index, `-1` on a miss.
    - `u`, `v`: barycentric weights of the triangle's second and third vertex (0 on a miss).
    """

    t: Float[Array, ...]
    triangle: Int[Array, ...]
    u: Float[Array, ...]
    v: Float[Array, ...]


# ---------------------------------------------------------------------------------------
# Build
# ---------------------------------------------------------------------------------------


def _area(lo, hi, axis=-1):
    """Half surface area of boxes whose xyz run along `axis`; 0 for empty (inverted) boxes."""
    e = np.maximum(hi - lo, 0.0)
    ex, ey, ez = (np.take(e, i, axis=axis) for i in range(3))
    return ex * ey + ey * ez + ez * ex


def _segment_positions(start, count):
    """Positions `start[k] + i` for `i < count[k]`, concatenated over `k`, and segment ids."""
    total = int(count.sum())
    seg = np.repeat(np.arange(len(count)), count)
    offsets = np.cumsum(count) - count
    pos = start[seg] + (np.arange(total) - offsets[seg])
    return pos, seg, offsets


def _bin_bounds(key, lo, hi, slots):
    """Per-slot box of the primitives whose `key` is the slot: lo and hi, each `(3, slots)`."""
    blo = np.full((3, slots), np.inf, dtype=np.float32)
    bhi = np.full((3, slots), -np.inf, dtype=np.float32)
    for d in range(3):
        np.minimum.at(blo[d], key, lo[:, d])
        np.maximum.at(bhi[d], key, hi[:, d])
    return blo, bhi


def _prefix(values, op):
    """Inclusive running `op` (np.minimum or np.maximum) over the leading (bin) axis."""
    out = np.empty_like(values)
    out[0] = values[0]
    for i in range(1, values.shape[0]):
        op(out[i - 1], values[i], out=out[i])
    return out


def _best_splits(cent, lo, hi, seg, k, node_area, cmin, cmax, bins):
    """SAH cost and position of the best binned split of each of `k` nodes.

    Arrays are bin-major (`(bins, xyz, k)`) so that the running minima over bins and the
    areas work on contiguous rows. Returns `(cost (k,), axis (k,), split (k,), bin_of (P, 3))`:
    primitives with `bin_of[:, axis] <= split` go left. `cost` is `inf` where no split
    separates anything.
    """
    extent = cmax - cmin
    scale = np.where(extent > 0, bins / np.where(extent > 0, extent, 1.0), 0.0)
    bin_of = np.clip(((cent - cmin[seg]) * scale[seg]).astype(np.int64), 0, bins - 1)
    best_cost = np.full(k, np.inf)
    best_axis = np.zeros(k, dtype=np.int64)
    best_split = np.zeros(k, dtype=np.int64)
    nodes = np.arange(k)
    for axis in range(3):
        key = bin_of[:, axis] * k + seg
        n = np.bincount(key, minlength=k * bins).reshape(bins, k)
        blo, bhi = _bin_bounds(key, lo, hi, k * bins)
        blo = blo.reshape(3, bins, k).transpose(1, 0, 2)  # (bins, xyz, k)
        bhi = bhi.reshape(3, bins, k).transpose(1, 0, 2)
        left = _area(_prefix(blo, np.minimum), _prefix(bhi, np.maximum), axis=1)[:-1]
        right = _area(_prefix(blo[::-1], np.minimum), _prefix(bhi[::-1], np.maximum), axis=1)
        right = right[::-1][1:]
        n_left = np.cumsum(n, axis=0)[:-1]
        n_right = n_left[-1:] + n[-1:] - n_left
        cost = COST_NODE + COST_TRIANGLE * (left * n_left + right * n_right) / node_area
        cost = np.where((n_left > 0) & (n_right > 0), cost, np.inf)
        split = np.argmin(cost, axis=0)
        c = cost[split, nodes]
        better = c < best_cost
        best_cost = np.where(better, c, best_cost)
        best_axis = np.where(better, axis, best_axis)
        best_split = np.where(better, split, best_split)
    return best_cost, best_axis, best_split, bin_of


def build(triangles, *, leaf_size: int = LEAF_SIZE, bins: int = BINS) -> BVH:
    """Build a BVH over triangles.

    **Arguments:**

    - `triangles`: vertex positions `(T, 3, 3)` (triangle, corner, xyz), any float dtype;
      stored as float32. `T = 0` gives an empty tree that every ray misses.
    - `leaf_size`: most triangles per leaf (the traversal unrolls this many tests).
    - `bins`: SAH bins per axis.

    **Returns:** a `BVH` of JAX arrays (see the module docstring for the layout).
    """
    tri = np.asarray(triangles, dtype=np.float32)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape (T, 3, 3), got {tri.shape}")
    if not np.isfinite(tri).all():
        bad = int(np.argwhere(~np.isfinite(tri).all(axis=(1, 2)))[0, 0])
        raise ValueError(f"triangle {bad} has a non-finite vertex: {tri[bad].tolist()}")
    t_count = tri.shape[0]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    cent = 0.5 * (lo + hi)
    order = np.arange(t_count, dtype=np.int64)
    cap = max(2 * t_count - 1, 1)
    n_lo = np.full((cap, 3), np.inf, dtype=np.float32)
    n_hi = np.full((cap, 3), -np.inf, dtype=np.float32)
    n_child = np.full(cap, -1, dtype=np.int64)
    n_start = np.zeros(cap, dtype=np.int64)
    n_count = np.zeros(cap, dtype=np.int64)
    n_count[0] = t_count
    num_nodes, depth = 1, 1
    ids = np.array([0])
    while ids.size:
        start, count = n_start[ids], n_count[ids]
        pos, seg, offsets = _segment_positions(start, count)
        prims = order[pos]
        if prims.size:
            p_lo, p_hi, p_c = lo[prims], hi[prims], cent[prims]
            n_lo[ids] = np.minimum.reduceat(p_lo, offsets, axis=0)
            n_hi[ids] = np.maximum.reduceat(p_hi, offsets, axis=0)
        if ids.size == 1 and count[0] == 0:
            break
        k = ids.size
        node_area = np.maximum(_area(n_lo[ids], n_hi[ids]), 1e-30)
        cmin = np.minimum.reduceat(p_c, offsets, axis=0)
        cmax = np.maximum.reduceat(p_c, offsets, axis=0)
        cost, axis, split, bin_of = _best_splits(
            p_c, p_lo, p_hi, seg, k, node_area, cmin, cmax, bins
        )
        leaf_cost = COST_TRIANGLE * count
        make_leaf = (count <= 1) | ((count <= leaf_size) & (leaf_cost <= cost))
        splitting = ~make_leaf
        if not splitting.any():
            break
        # Partition each splitting node's range: left side first, stable within each side.
        go_left = bin_of[np.arange(prims.size), axis[seg]] <= split[seg]
        median = ~np.isfinite(cost)
        rank_in_seg = np.arange(prims.size) - offsets[seg]
        go_left = np.where(median[seg], rank_in_seg < count[seg] // 2, go_left)
        moving = splitting[seg]
        left_csum = np.cumsum(go_left & moving)
        left_before = left_csum - (go_left & moving)
        seg_left_start = left_before[offsets]
        n_left = np.bincount(seg, weights=go_left & moving, minlength=k).astype(np.int64)
        local_left = left_before - seg_left_start[seg]
        local_right = rank_in_seg - local_left
        new_local = np.where(go_left, local_left, n_left[seg] + local_right)
        new_pos = start[seg] + np.where(moving, new_local, rank_in_seg)
        order[new_pos] = prims
        # Children: two adjacent nodes per split node.
        parents = ids[splitting]
        s = parents.size
        first = num_nodes + 2 * np.arange(s)
        n_child[parents] = first
        nl = n_left[splitting]
        n_start[first] = n_start[parents]
        n_count[first] = nl
        n_start[first + 1] = n_start[parents] + nl
        n_count[first + 1] = n_count[parents] - nl
        n_count[parents] = 0
        num_nodes += 2 * s
        depth += 1
        ids = np.stack([first, first + 1], axis=1).reshape(-1)
    return _flatten(tri, order, n_lo, n_hi, n_child, n_start, n_count, num_nodes, depth, leaf_size)


def _flatten(tri, order, n_lo, n_hi, n_child, n_start, n_count, num_nodes, depth, leaf_size):
    """Pack the built nodes into the traversal layout of the module docstring."""
    n = num_nodes
    child = n_child[:n]
    internal = child >= 0
    leaves = np.flatnonzero(~internal)
    child_out = child.copy()
    child_out[leaves] = -1 - np.arange(leaves.size)
    boxes = np.zeros((n, 2, 2, 3), dtype=np.float32)
    first = child[internal]
    for k in range(2):
        boxes[internal, k, 0] = n_lo[first + k]
        boxes[internal, k, 1] = n_hi[first + k]
    slot = np.arange(leaf_size)
    start, count = n_start[leaves], n_count[leaves]
    used = slot[None, :] < count[:, None]
    pos = np.where(used, start[:, None] + slot[None, :], 0)
    ids = np.where(used, order[pos] if order.size else -1, -1)
    leaf_tris = np.where(used[..., None, None], tri[np.maximum(ids, 0)] if tri.size else 0, np.nan)
    root = np.stack([n_lo[0], n_hi[0]]) if tri.size else np.zeros((2, 3))
    return BVH(
        root=jnp.asarray(root, dtype=jnp.float32),
        child=jnp.asarray(child_out, dtype=jnp.int32),
        boxes=jnp.asarray(boxes),
        leaf_triangles=jnp.asarray(leaf_tris, dtype=jnp.float32),
        leaf_ids=jnp.asarray(ids, dtype=jnp.int32),
        stack_size=max(depth, 1),
    )


# ---------------------------------------------------------------------------------------
# Traversal (one ray; vmapped by the public functions)
# ---------------------------------------------------------------------------------------


class _Ray(NamedTuple):
    o: Float[Array, 3]
    inv_d: Float[Array, 3]
    axes: Float[Array, "3 3"]  # rows: one-hot selectors of the watertight axes kx, ky, kz
    shear: Float[Array, 3]  # Sx, Sy, Sz


def _dot(a, b):
    """`a · b` over the last axis, written out so that XLA fuses it with its neighbours."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _prepare_ray(o, d) -> _Ray:
    safe = jnp.where(jnp.abs(d) < _TINY, jnp.where(d < 0, -_TINY, _TINY), d)
    kz = jnp.argmax(jnp.abs(d))
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    flip = d[kz] < 0
    kx, ky = jnp.where(flip, ky, kx), jnp.where(flip, kx, ky)
    eye = jnp.eye(3, dtype=d.dtype)
    axes = jnp.stack([eye[kx], eye[ky], eye[kz]])
    dz = safe[kz]
    shear = jnp.stack([d[kx] / dz, d[ky] / dz, 1.0 / dz])
    return _Ray(o, 1.0 / safe, axes, shear)


def _boxes(ray: _Ray, lo, hi, t_lo, t_hi):
    """Slab test of boxes `(..., 3)`: `(hit, entry distance)`, each `(...)`."""
    t0 = (lo - ray.o) * ray.inv_d
    t1 = (hi - ray.o) * ray.inv_d
    near = jnp.maximum(jnp.max(jnp.minimum(t0, t1), axis=-1), t_lo)
    far = jnp.minimum(jnp.min(jnp.maximum(t0, t1), axis=-1) * _FAR_SCALE, t_hi)
    return near <= far, near


def _edge(ax, ay, bx, by):
    """The edge function `bx·ay - by·ax` of the directed edge a→b, evaluated on the two
    endpoints in a canonical (lexicographic) order and negated when they were swapped.

    The two triangles sharing an edge see it in opposite directions; evaluating the very same
    expression on the same operands makes their values exact negatives of each other even
    when the compiler contracts `x·y - z·w` into a fused multiply-add, which would otherwise
    round the two differently and let a ray slip through the shared edge."""
    swap = (ax > bx) | ((ax == bx) & (ay > by))
    px, py = jnp.where(swap, bx, ax), jnp.where(swap, by, ay)
    qx, qy = jnp.where(swap, ax, bx), jnp.where(swap, ay, by)
    value = qx * py - qy * px
    return jnp.where(swap, -value, value)


def _triangles(ray: _Ray, tris, t_lo, t_hi):
    """Watertight test of triangles `(S, 3, 3)`: `(hit, t, u, v)`, each `(S,)`."""
    rel = tris - ray.o  # (S, corner, xyz)
    x = _dot(rel, ray.axes[0])
    y = _dot(rel, ray.axes[1])
    z = _dot(rel, ray.axes[2])
    sx, sy, sz = ray.shear[0], ray.shear[1], ray.shear[2]
    px, py = x - sx * z, y - sy * z  # (S, corner)
    e0 = _edge(px[:, 1], py[:, 1], px[:, 2], py[:, 2])
    e1 = _edge(px[:, 2], py[:, 2], px[:, 0], py[:, 0])
    e2 = _edge(px[:, 0], py[:, 0], px[:, 1], py[:, 1])
    det = e0 + e1 + e2
    mixed = ((e0 < 0) | (e1 < 0) | (e2 < 0)) & ((e0 > 0) | (e1 > 0) | (e2 > 0))
    ok = ~mixed & (det != 0)
    safe_det = jnp.where(ok, det, 1.0)
    t = sz * (e0 * z[:, 0] + e1 * z[:, 1] + e2 * z[:, 2]) / safe_det
    ok = ok & (t > t_lo) & (t < t_hi)
    return ok, t, e1 / safe_det, e2 / safe_det


def _leaf_closest(bvh: BVH, ray: _Ray, leaf, t_lo, best):
    """Closest of the current best and the leaf's hits: `(t, leaf * S + slot, u, v)`."""
    hit, t, u, v = _triangles(ray, bvh.leaf_triangles[leaf], t_lo, best[0])
    t = jnp.where(hit, t, jnp.inf)
    k = jnp.argmin(t)
    better = hit[k]
    new = (t[k], leaf * bvh.leaf_size + k.astype(jnp.int32), u[k], v[k])
    return jax.tree.map(lambda a, b: jnp.where(better, a, b), new, best)


def _traverse_closest(bvh: BVH, o, d, t_lo, t_hi) -> Hit:
    ray = _prepare_ray(o, d)
    root_hit, root_near = _boxes(ray, bvh.root[0], bvh.root[1], t_lo, t_hi)
    neg = jnp.array(-1, dtype=jnp.int32)
    zero = jnp.zeros((), dtype=o.dtype)
    slots = jnp.arange(bvh.stack_size, dtype=jnp.int32)
    init = (
        jnp.where(root_hit, 0, neg),  # node to process, -1 when done
        root_near,  # its entry distance
        jnp.zeros(bvh.stack_size, dtype=jnp.int32),  # stack of nodes
        jnp.zeros(bvh.stack_size, dtype=o.dtype),  # their entry distances
        jnp.zeros((), dtype=jnp.int32),  # stack pointer
        (jnp.asarray(t_hi, dtype=o.dtype), neg, zero, zero),  # best (t, slot, u, v)
    )

    def body(state):
        node, near, stack, stack_t, sp, best = state
        live = near <= best[0]
        ref = bvh.child[node]
        is_leaf = ref < 0
        leaf_best = _leaf_closest(bvh, ray, jnp.maximum(-1 - ref, 0), t_lo, best)
        best = jax.tree.map(lambda a, b: jnp.where(live & is_leaf, a, b), leaf_best, best)
        box = bvh.boxes[node]
        hits, nears = _boxes(ray, box[:, 0], box[:, 1], t_lo, best[0])
        h0, h1 = hits[0], hits[1]
        descend = live & ~is_leaf & (h0 | h1)
        first_is_0 = h0 & (~h1 | (nears[0] <= nears[1]))
        c0 = jnp.maximum(ref, 0)
        near_child = jnp.where(first_is_0, c0, c0 + 1)
        near_t = jnp.where(first_is_0, nears[0], nears[1])
        push = descend & h0 & h1
        write = push & (slots == sp)
        stack = jnp.where(write, jnp.where(first_is_0, c0 + 1, c0), stack)
        stack_t = jnp.where(write, jnp.where(first_is_0, nears[1], nears[0]), stack_t)
        sp = jnp.where(push, sp + 1, sp)
        top = slots == sp - 1  # all False on an empty stack
        popped = jnp.where(sp == 0, neg, jnp.sum(jnp.where(top, stack, 0)))
        popped_t = jnp.sum(jnp.where(top, stack_t, 0.0))
        node = jnp.where(descend, near_child, popped)
        near = jnp.where(descend, near_t, popped_t)
        sp = jnp.where(descend, sp, jnp.maximum(sp - 1, 0))
        return node, near, stack, stack_t, sp, best

    state = jax.lax.while_loop(lambda s: s[0] >= 0, body, init)
    t, slot, u, v = state[5]
    found = slot >= 0
    triangle = jnp.where(found, bvh.leaf_ids.reshape(-1)[jnp.maximum(slot, 0)], neg)
    return Hit(jnp.where(found, t, jnp.inf), triangle, u, v)


def _traverse_any(bvh: BVH, o, d, t_lo, t_hi):
    ray = _prepare_ray(o, d)
    root_hit, _ = _boxes(ray, bvh.root[0], bvh.root[1], t_lo, t_hi)
    neg = jnp.array(-1, dtype=jnp.int32)
    slots = jnp.arange(bvh.stack_size, dtype=jnp.int32)
    init = (
        jnp.where(root_hit, 0, neg),
        jnp.zeros(bvh.stack_size, dtype=jnp.int32),
        jnp.zeros((), dtype=jnp.int32),
        jnp.zeros((), dtype=bool),
    )

    def body(state):
        node, stack, sp, found = state
        ref = bvh.child[node]
        is_leaf = ref < 0
        tris = bvh.leaf_triangles[jnp.maximum(-1 - ref, 0)]
        found = found | (is_leaf & jnp.any(_triangles(ray, tris, t_lo, t_hi)[0]))
        box = bvh.boxes[node]
        hits, _ = _boxes(ray, box[:, 0], box[:, 1], t_lo, t_hi)
        h0, h1 = hits[0], hits[1]
        descend = ~is_leaf & (h0 | h1)
        c0 = jnp.maximum(ref, 0)
        push = descend & h0 & h1
        stack = jnp.where(push & (slots == sp), c0 + 1, stack)
        sp = jnp.where(push, sp + 1, sp)
        popped = jnp.where(sp == 0, neg, jnp.sum(jnp.where(slots == sp - 1, stack, 0)))
        node = jnp.where(found, neg, jnp.where(descend, jnp.where(h0, c0, c0 + 1), popped))
        sp = jnp.where(descend, sp, jnp.maximum(sp - 1, 0))
        return node, stack, sp, found

    return jax.lax.while_loop(lambda s: s[0] >= 0, body, init)[3]


def _broadcast_rays(origins, directions, *limits):
    origins = jnp.asarray(origins)
    dtype = jnp.result_type(origins.dtype, jnp.float32)
    directions = jnp.asarray(directions, dtype=dtype)
    origins = origins.astype(dtype)
    shape = jnp.broadcast_shapes(origins.shape[:-1], directions.shape[:-1])
    o = jnp.broadcast_to(origins, shape + (3,)).reshape(-1, 3)
    d = jnp.broadcast_to(directions, shape + (3,)).reshape(-1, 3)
    lims = [jnp.broadcast_to(jnp.asarray(x, dtype=dtype), shape).reshape(-1) for x in limits]
    return shape, o, d, lims


def _as_dtype(bvh: BVH, dtype) -> BVH:
    """The tree's float arrays in `dtype` (float32 trees serve float64 rays in tests)."""
    return eqx.tree_at(
        lambda b: (b.root, b.boxes, b.leaf_triangles),
        bvh,
        (bvh.root.astype(dtype), bvh.boxes.astype(dtype), bvh.leaf_triangles.astype(dtype)),
    )


@jax.jit
def intersect(bvh: BVH, origins, directions, tmin=0.0, tmax=jnp.inf) -> Hit:
    """Closest hit of each ray with parameter `t` in the open interval `(tmin, tmax)`.

    **Arguments:**

    - `bvh`: a tree from `build`.
    - `origins`, `directions`: `(..., 3)`, world frame; directions need not be unit (`t` is
      then measured in units of their length) and may have zero components.
    - `tmin`, `tmax`: scalars or arrays broadcastable to the ray batch shape.

    **Returns:** a `Hit` of arrays with the batch shape `(...)`.
    """
    shape, o, d, (lo, hi) = _broadcast_rays(origins, directions, tmin, tmax)
    tree = _as_dtype(bvh, o.dtype)
    hit = jax.vmap(_traverse_closest, in_axes=(None, 0, 0, 0, 0))(tree, o, d, lo, hi)
    return Hit(*(x.reshape(shape) for x in hit))


@jax.jit
def occluded(bvh: BVH, origins, directions, tmax, tmin=0.0) -> Bool[Array, ...]:
    """Whether each ray hits any triangle with `t` in `(tmin, tmax)` (shadow rays).

    **Arguments:** as for `intersect`; `tmax` is required (for a shadow ray towards a point
    at `origin + direction`, pass `tmax = 1 - ε`).

    **Returns:** a boolean array with the batch shape.
    """
    shape, o, d, (lo, hi) = _broadcast_rays(origins, directions, tmin, tmax)
    tree = _as_dtype(bvh, o.dtype)
    found = jax.vmap(_traverse_any, in_axes=(None, 0, 0, 0, 0))(tree, o, d, lo, hi)
    return found.reshape(shape)
