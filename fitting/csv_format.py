"""Samples as plain CSV: `theta_i, phi_i, theta_o, phi_o, r, g, b[, weight]`, angles in degrees.

One header line naming the columns; optionally a first line `# meta: {JSON}` (written by
`save`, so that a round trip keeps the metadata). `θ` is the polar angle from the normal, `φ`
the azimuth from the local `x` axis, in the local frame of DESIGN.md (`wi` towards the light,
`wo` towards the viewer); values are RGB BRDF values in 1/sr without the cosine.

Without a `weight` column every sample gets the same weight `(2π)² / N` (`N` the samples
kept): right for samples
spread uniformly over the pair of hemispheres, and otherwise only a stand-in (the metadata
says `"weights": "equal"`). A row with `|θ| >= 90°` (any `θ` outside `(-90°, 90°)`, such as
`300°`) is below the horizon: an error naming the row, unless
`load(..., drop_below_horizon=True)` drops and counts it. `φ` may take any finite value.
The metadata line must hold a JSON object (nested at most
`common.strict_json.MAX_DEPTH` deep). Files as spreadsheets write them read as the plain file
does: a UTF-8 byte-order mark (Excel's "CSV UTF-8"), CRLF line ends, header names with
surrounding spaces or double quotes. Every problem with a file raises
`fitting.samples.SamplesFileError` naming the file (and the row or line). Numbers are written with 17
significant digits, so values and weights round-trip exactly; directions round-trip to about
`1e-15` through the degrees.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

from common import memory, strict_json
from common.atomic import atomic_path

from .samples import Samples, SamplesFileError, SamplesFileNotFound, now

COLUMNS = ("theta_i", "phi_i", "theta_o", "phi_o", "r", "g", "b")
WEIGHT = "weight"
_META = "# meta:"
TEXT_COPIES = 16  # bytes held while parsing, per byte of text (lines, parsed floats, arrays)


def directions_from_degrees(theta, phi) -> np.ndarray:
    """Unit vectors `(N, 3)` of polar angle `theta` and azimuth `phi` in degrees, for
    `|θ| <= 180°`; `z` is 0 exactly at `|θ| = 90°` (not `cos(π/2) ≈ 6e-17`) and negative
    beyond."""
    t, p = np.radians(theta), np.radians(phi)
    z = np.where(np.abs(theta) == 90.0, 0.0, np.cos(t))
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), z], axis=-1)


def degrees_from_directions(w) -> tuple[np.ndarray, np.ndarray]:
    """`(θ, φ)` in degrees of unit vectors `(N, 3)`, `φ` in `(-180°, 180°]`."""
    theta = np.degrees(np.arccos(np.clip(w[:, 2], -1.0, 1.0)))
    return theta, np.degrees(np.arctan2(w[:, 1], w[:, 0]))


def save(samples: Samples, path: str | os.PathLike) -> Path:
    """Write `samples` (with their weights and metadata) as CSV, atomically."""
    path = Path(path)
    ti, pi = degrees_from_directions(samples.wi)
    to, po = degrees_from_directions(samples.wo)
    table = np.column_stack([ti, pi, to, po, samples.value, samples.weight])
    buf = io.StringIO()
    buf.write(f"{_META} {json.dumps(samples.meta)}\n")
    np.savetxt(
        buf, table, fmt="%.17g", delimiter=",", header=",".join((*COLUMNS, WEIGHT)), comments=""
    )
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())
    return path


def _header(path: Path, line: str) -> list[str]:
    names = [name.strip().strip('"').strip().lower() for name in line.split(",")]
    if tuple(names[:7]) != COLUMNS or names[7:] not in ([], [WEIGHT]):
        raise SamplesFileError(
            path, f"header {line.strip()!r}; expected {','.join(COLUMNS)}[,{WEIGHT}]"
        )
    return names


def _read_meta(path: Path, lines: list[str]) -> dict:
    """The metadata of the first line (removed from `lines`), or `{}` without one."""
    if not (lines and lines[0].startswith(_META)):
        return {}
    try:
        meta = strict_json.loads(lines.pop(0)[len(_META) :])
    except ValueError as exc:
        raise SamplesFileError(path, f"line 1: metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise SamplesFileError(
            path, f"line 1: metadata must be a JSON object, got {type(meta).__name__} {meta!r}"
        )
    return meta


def _below_horizon_rows(path: Path, data: np.ndarray, drop: bool) -> np.ndarray:
    """Mask of the rows with a `θ` outside `(-90°, 90°)`; without `drop`, the first such
    row is an error."""
    outside = np.abs(data[:, [0, 2]]) >= 90.0
    rows = outside.any(axis=1)
    if rows.any() and not drop:
        i = int(np.flatnonzero(rows)[0])
        column = COLUMNS[0] if outside[i, 0] else COLUMNS[2]
        angle = data[i, 0] if outside[i, 0] else data[i, 2]
        raise SamplesFileError(
            path, f"data row {i} (counted from 0 after the header): {column} = {angle:g} "
                  "degrees is at or below the horizon (|theta| < 90 is required); load with "
                  "drop_below_horizon=True to drop such rows"
        )
    return rows


def load(path: str | os.PathLike, drop_below_horizon: bool = False) -> Samples:
    """Read a CSV of samples (see the module docstring).

    **Arguments:**

    - `path`: the CSV file.
    - `drop_below_horizon`: drop (and count) rows with a direction at or below the horizon
      instead of failing on them.
    """
    path = Path(path)
    if not path.is_file():
        raise SamplesFileNotFound(path, "no such CSV file")
    memory.check(TEXT_COPIES * path.stat().st_size, f"reading the CSV file {path}")
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise SamplesFileError(path, f"not a CSV text file ({exc})") from None
    meta = _read_meta(path, lines)
    if not lines:
        raise SamplesFileError(path, "no header line")
    names = _header(path, lines[0])
    try:
        data = np.loadtxt(lines[1:], delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise SamplesFileError(path, f"data rows (counted from 0 after the header): {exc}") \
            from None
    if data.shape[1] != len(names) and data.size:
        raise SamplesFileError(path, f"{data.shape[1]} columns, but the header names "
                                     f"{len(names)}")
    data = data.reshape(-1, len(names))
    below = _below_horizon_rows(path, data, drop_below_horizon)
    wi = directions_from_degrees(np.where(below, 90.0, data[:, 0]), data[:, 1])
    wo = directions_from_degrees(np.where(below, 90.0, data[:, 2]), data[:, 3])
    if len(names) == 8:
        weight = data[:, 7]
    else:
        above = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        share = int(above.sum()) if drop_below_horizon else len(data)
        weight = np.full(len(data), (2.0 * np.pi) ** 2 / max(share, 1))
        meta = {**meta, "weights": "equal"}
    meta = {
        "source": {"kind": "csv", "path": str(path.resolve())},
        "mode": "measured",
        "created": now(),
        **meta,
    }
    build = Samples.above_horizon if drop_below_horizon else Samples
    try:
        return build(wi, wo, data[:, 4:7], weight, meta)
    except ValueError as exc:
        raise SamplesFileError(path, str(exc)) from None
