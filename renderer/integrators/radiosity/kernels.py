"""The per-pair loops of the form factors, compiled by `numba` for the host CPU (parallel
over receivers, cached on disk): the closed form of every receiver-shooter pair, and the
shadow-ray segments of the pairs that exchange light. `renderer.integrators.radiosity.
form_factors` says what they compute; the arrays are float64 unless named otherwise.

The jitter of the shadow rays' end points is a counter-based hash (SplitMix64) of the seed,
the pair and the ray, so that it does not depend on how the loop is split into threads.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_TWO_PI = 2.0 * math.pi


@numba.njit(cache=True, inline="always")
def _lambert(x, n, poly, count):
    """Lambert's contour formula from point `x` (normal `n`) to the polygon `poly[:count]`."""
    total = 0.0
    for k in range(count):
        a0, a1, a2 = poly[k, 0] - x[0], poly[k, 1] - x[1], poly[k, 2] - x[2]
        m = (k + 1) % count
        b0, b1, b2 = poly[m, 0] - x[0], poly[m, 1] - x[1], poly[m, 2] - x[2]
        la = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        lb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        if la <= 0.0 or lb <= 0.0:
            continue
        a0, a1, a2 = a0 / la, a1 / la, a2 / la
        b0, b1, b2 = b0 / lb, b1 / lb, b2 / lb
        c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        sin = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        if sin <= 0.0:
            continue
        gamma = math.atan2(sin, a0 * b0 + a1 * b1 + a2 * b2)
        total += gamma * (c0 * n[0] + c1 * n[1] + c2 * n[2]) / sin
    return abs(total) / _TWO_PI


@numba.njit(cache=True, inline="always")
def _height(point, x, n):
    """Signed distance of `point` from the plane through `x` of unit normal `n`."""
    return (point[0] - x[0]) * n[0] + (point[1] - x[1]) * n[1] + (point[2] - x[2]) * n[2]


@numba.njit(cache=True)
def point_to_triangle(x, n, tri, ny, poly, eps):
    """Form factor from point `x` (unit normal `n`) to the part of triangle `tri (3, 3)`
    (unit normal `ny`) in front of `x`'s tangent plane; 0 where `x` is not more than `eps`
    in front of the triangle, or no corner is more than `eps` in front of `x` (coplanar,
    back to back: float rounding must not make a patch see itself). `poly (4, 3)` is
    scratch space for the clipped polygon."""
    if _height(x, tri[0], ny) <= eps:
        return 0.0
    h = (_height(tri[0], x, n), _height(tri[1], x, n), _height(tri[2], x, n))
    if max(h[0], h[1], h[2]) <= eps:
        return 0.0
    count = 0
    for v in range(3):  # Sutherland-Hodgman against the plane h = 0
        w = (v + 1) % 3
        if h[v] >= 0.0:
            poly[count] = tri[v]
            count += 1
        if (h[v] >= 0.0) != (h[w] >= 0.0):
            t = h[v] / (h[v] - h[w])
            for c in range(3):
                poly[count, c] = tri[v, c] + t * (tri[w, c] - tri[v, c])
            count += 1
    if count < 3:
        return 0.0
    return _lambert(x, n, poly, count)


@numba.njit(parallel=True, cache=True)
def closed_forms(points, normals, corners, shooter_normals, eps):
    """`F (R, K)`: `point_to_triangle` from each receiver point `(R, 3)` to each shooter
    `(K, 3, 3)`, with the tolerance `eps` (metres)."""
    r_count, k_count = points.shape[0], corners.shape[0]
    out = np.zeros((r_count, k_count))
    for r in numba.prange(r_count):
        poly = np.empty((4, 3))
        x, n = points[r], normals[r]
        for k in range(k_count):
            out[r, k] = point_to_triangle(x, n, corners[k], shooter_normals[k], poly, eps)
    return out


@numba.njit(cache=True, inline="always")
def _uniform(state):
    """The next state of SplitMix64 and a uniform float in [0, 1) from it."""
    state = state + np.uint64(0x9E3779B97F4A7C15)
    z = state
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return state, float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(parallel=True, cache=True)
def segments(points, normals, corners, shooter_normals, recv, shot, fine, first, cells, lift,
             t_eps, seed, origin, direction, tmax):
    """Fill `origin, direction (N, 3)` and `tmax (N,)` (float32) with the shadow rays of
    pairs `(recv[l], shot[l])`, pair `l`'s from row `first[l]` on: from the receiver point
    lifted by `lift` along its normal to one jittered point in each stratum `cells (S, 3,
    3)` (barycentric) of the shooter where `fine[l]`, else to one point anywhere on it (one
    ray), lifted likewise, `t_eps` of each end left out."""
    whole = np.zeros((1, 3, 3))
    for m in range(3):
        whole[0, m, m] = 1.0
    for pair in numba.prange(recv.shape[0]):
        r, k = recv[pair], shot[pair]
        strata = cells if fine[pair] else whole
        state = np.uint64(seed) * np.uint64(0x632BE59BD9B4E019) + np.uint64(pair)
        x0 = points[r, 0] + lift * normals[r, 0]
        x1 = points[r, 1] + lift * normals[r, 1]
        x2 = points[r, 2] + lift * normals[r, 2]
        for s in range(strata.shape[0]):
            state, u1 = _uniform(state)
            state, u2 = _uniform(state)
            root = math.sqrt(u1)
            w0, w1, w2 = 1.0 - root, root * (1.0 - u2), root * u2
            y0 = lift * shooter_normals[k, 0] - x0
            y1 = lift * shooter_normals[k, 1] - x1
            y2 = lift * shooter_normals[k, 2] - x2
            for m in range(3):
                bary = w0 * strata[s, 0, m] + w1 * strata[s, 1, m] + w2 * strata[s, 2, m]
                y0 += bary * corners[k, m, 0]
                y1 += bary * corners[k, m, 1]
                y2 += bary * corners[k, m, 2]
            length = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
            inv = 1.0 / length if length > 0.0 else 0.0
            ray = first[pair] + s
            direction[ray, 0], direction[ray, 1], direction[ray, 2] = y0 * inv, y1 * inv, y2 * inv
            origin[ray, 0] = x0 + t_eps * y0
            origin[ray, 1] = x1 + t_eps * y1
            origin[ray, 2] = x2 + t_eps * y2
            tmax[ray] = (1.0 - 2.0 * t_eps) * length
