"""Rusinkiewicz half/difference coordinates, and the table layout of the MERL database.

**Coordinates** (Rusinkiewicz 1998): `h = normalize(wi + wo)` with polar angles
`(θh, φh)`; the difference vector `d` is `wi` expressed in the frame where `h` is the pole,
`d = Ry(-θh) Rz(-φh) wi`, with polar angles `(θd, φd)`. All angles in radians, directions in
the local frame of DESIGN.md (normal `+z`, `wi` towards the light, `wo` towards the viewer).

**Measure**: `dωi dωo = 4 cos θd dωh dωd`, so a cell of the table has the solid-angle weight
`4 ∫cos θd sin θd dθd ∫sin θh dθh Δφd Δφh` (in sr²).

**MERL's table** (Matusik et al. 2003, `BRDFRead.cpp`): cells `(θh, θd, φd)` of
`90 x 90 x 180`; the flat index is `φd + 180 (θd + 90 θh)`. `θh` is warped: its index is
`floor(90 sqrt(θh / (π/2)))`, so that the cells crowd near the specular peak; `θd` and `φd`
are uniform on `[0, π/2)` and `[0, π)`. `φd` covers half a turn because the table assumes
reciprocity (`φd + π` swaps `wi` and `wo`), and `φh` is absent because it assumes isotropy:
each cell stands for a whole ring of `φh` and for both orders of the pair, and its weight
includes the `2π` and the factor 2.
"""

from __future__ import annotations

import numpy as np

MERL_CELLS = (90, 90, 180)


def to_halfdiff(wi, wo):
    """`(θh, φh, θd, φd)` of direction pairs `(..., 3)`; `φh`, `φd` in `(-π, π]`."""
    wi, wo = np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64)
    h = wi + wo
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    theta_h = np.arccos(np.clip(h[..., 2], -1.0, 1.0))
    phi_h = np.arctan2(h[..., 1], h[..., 0])
    # d = Ry(-θh) Rz(-φh) wi
    c, s = np.cos(phi_h), np.sin(phi_h)
    x, y = c * wi[..., 0] + s * wi[..., 1], -s * wi[..., 0] + c * wi[..., 1]
    ct, st = np.cos(theta_h), np.sin(theta_h)
    d = np.stack([ct * x - st * wi[..., 2], y, st * x + ct * wi[..., 2]], axis=-1)
    theta_d = np.arccos(np.clip(d[..., 2], -1.0, 1.0))
    phi_d = np.arctan2(d[..., 1], d[..., 0])
    return theta_h, phi_h, theta_d, phi_d


def from_halfdiff(theta_h, theta_d, phi_d, phi_h=0.0):
    """Direction pairs `(wi, wo)`, each `(..., 3)`, of half/difference angles (radians)."""
    theta_h, theta_d, phi_d, phi_h = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (theta_h, theta_d, phi_d, phi_h))
    )
    st_d = np.sin(theta_d)
    d = np.stack([st_d * np.cos(phi_d), st_d * np.sin(phi_d), np.cos(theta_d)], axis=-1)
    # wi = Rz(φh) Ry(θh) d
    ct, st = np.cos(theta_h), np.sin(theta_h)
    x, z = ct * d[..., 0] + st * d[..., 2], -st * d[..., 0] + ct * d[..., 2]
    c, s = np.cos(phi_h), np.sin(phi_h)
    wi = np.stack([c * x - s * d[..., 1], s * x + c * d[..., 1], z], axis=-1)
    h = np.stack([st * c, st * s, ct], axis=-1)
    wo = 2.0 * np.sum(wi * h, axis=-1, keepdims=True) * h - wi
    return wi, wo


def theta_h_edges(n: int) -> np.ndarray:
    """The `n + 1` cell edges of MERL's warped `θh` axis: `(i / n)² π/2`."""
    return (np.arange(n + 1) / n) ** 2 * (np.pi / 2)


def cell_index(theta_h, theta_d, phi_d, cells=MERL_CELLS):
    """MERL's cell indices `(i_h, i_d, i_φ)` of half/difference angles (radians).

    `φd` is folded into `[0, π)` by reciprocity (`φd < 0` maps to `φd + π`); indices are
    clamped to the table, as in MERL's reference code.
    """
    n_h, n_d, n_p = cells
    theta_h, theta_d, phi_d = (np.asarray(a, dtype=np.float64) for a in (theta_h, theta_d, phi_d))
    i_h = np.floor(np.sqrt(np.maximum(theta_h, 0.0) / (np.pi / 2)) * n_h)
    i_d = np.floor(theta_d / (np.pi / 2) * n_d)
    phi_d = np.where(phi_d < 0, phi_d + np.pi, phi_d)
    i_p = np.floor(phi_d / np.pi * n_p)
    indices = zip((i_h, i_d, i_p), cells, strict=True)
    return tuple(np.clip(i, 0, n - 1).astype(np.int64) for i, n in indices)


def cell_centres(cells=MERL_CELLS):
    """`(θh, θd, φd)`, each `(n_h, n_d, n_φ)`: the cell centres (in MERL's warped `θh`)."""
    n_h, n_d, n_p = cells
    theta_h = ((np.arange(n_h) + 0.5) / n_h) ** 2 * (np.pi / 2)
    theta_d = (np.arange(n_d) + 0.5) / n_d * (np.pi / 2)
    phi_d = (np.arange(n_p) + 0.5) / n_p * np.pi
    return np.meshgrid(theta_h, theta_d, phi_d, indexing="ij")


def cell_weights(cells=MERL_CELLS) -> np.ndarray:
    """Solid-angle weight of each cell, `(n_h, n_d, n_φ)` in sr² (see the module docstring).

    The weights of all cells sum to `8π²`: the pairs whose half vector is above the horizon,
    half of `S² x S²`; about half of that has both directions above the horizon.
    """
    n_h, n_d, n_p = cells
    edges_h = theta_h_edges(n_h)
    dcos_h = np.cos(edges_h[:-1]) - np.cos(edges_h[1:])
    edges_d = np.arange(n_d + 1) / n_d * (np.pi / 2)
    dsin2_d = np.diff(np.sin(edges_d) ** 2) / 2.0  # ∫ cos θd sin θd dθd
    per_cell = 4.0 * (np.pi / n_p) * (2.0 * np.pi) * 2.0  # 4 Δφd · 2π (φh) · 2 (reciprocity)
    return per_cell * dcos_h[:, None, None] * dsin2_d[None, :, None] * np.ones(n_p)
