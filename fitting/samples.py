"""Measurement samples of a BRDF, and their one file format.

**Conventions** (DESIGN.md): local shading frame with the normal at `+z`; `wi` is the unit
direction towards the light, `wo` towards the viewer, both above the horizon (`z > 0`).
`value` is the RGB BRDF value `f(wi, wo)` in 1/sr, **cosine excluded**. `weight` is the
solid-angle weight of each pair under its acquisition plan, in sr², so that
`sum(weight * g(wi, wo))` estimates `∫∫ g dωi dωo` over the pair of hemispheres; for
example `sum(weight)` estimates `(2π)²`.

**Validation.** `Samples(...)` rejects, with a `ValueError` naming the field and the first
offending index: mismatched shapes or lengths, an empty set, NaN or infinite entries, negative
values or weights, directions that are not unit (`| |w| - 1 | > UNIT_TOLERANCE`) and directions
at or below the horizon. Nothing is altered silently; the only way to drop samples is the
explicit `Samples.above_horizon(...)` (or `load(..., drop_below_horizon=True)`), which records
the number it dropped in `meta["dropped"]["below_horizon"]` (`meta["dropped"]` maps each
reason for dropping, such as MERL's `"invalid"` entries, to a count).

**Metadata.** `meta` is a JSON object; it always holds the keys of `META_KEYS`: `source`
(the BSDF measured), `plan`, `mode` (`"eval"`, `"image"`, `"measured"`), `spp`, `seed`,
`created` (ISO 8601, UTC) and `version` (the file format version). Missing keys are added on
construction (`None`, or now and `FORMAT_VERSION`); `meta` is normalised through JSON so that
a file round trip returns it exactly.

**File format** (`save`/`load`): one `.npz` with the float64 arrays `wi`, `wo`, `value`,
`weight`, the metadata as a JSON string in `meta`, and the strings `format`
(`"brdf-workbench samples"`) and `version`. Written atomically; `load(save(s))` is exact.

**Reading bad files.** `load` reads only the members the format names, and checks each
member's uncompressed size before decompressing it (the arrays against the memory limit of
`common.memory`, the metadata against `MAX_META_BYTES`), so a small file cannot expand into
gigabytes. Every problem with a file (missing, not a zip archive, truncated, a member
missing or of the wrong kind, invalid samples) raises `SamplesFileError`, a `ValueError`
whose message starts with the file's path; a missing file raises `SamplesFileNotFound`, which
is also a `FileNotFoundError`.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from common import memory, strict_json
from common.atomic import atomic_path

FORMAT = "brdf-workbench samples"
FORMAT_VERSION = 1
UNIT_TOLERANCE = 1e-5
META_KEYS = ("source", "plan", "mode", "spp", "seed", "created", "version")
_ARRAYS = ("wi", "wo", "value", "weight")
_SMALL = ("meta", "format", "version")
MAX_META_BYTES = 64 << 20  # the metadata, format and version members together
LOAD_COPIES = 3  # the arrays are held about three times while loading: read, float64, frozen


class SamplesFileError(ValueError):
    """A samples file that cannot be read; the message starts with its path (`path`)."""

    def __init__(self, path: str | os.PathLike, message: str):
        super().__init__(f"{path}: {message}")
        self.path = Path(path)


class SamplesFileNotFound(SamplesFileError, FileNotFoundError):
    """A samples file that does not exist."""


def now() -> str:
    """The current time, ISO 8601 in UTC (the `created` field of the metadata)."""
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _first(mask: np.ndarray) -> int:
    """Index of the first row of `mask` (1-D, or 2-D reduced over its last axis) that is set."""
    rows = mask if mask.ndim == 1 else mask.any(axis=-1)
    return int(np.flatnonzero(rows)[0])


def _normalise_meta(meta) -> dict:
    if not isinstance(meta, dict):
        raise ValueError(f"meta: must be a dict, got {type(meta).__name__}")
    try:
        meta = json.loads(json.dumps(meta, allow_nan=False))
    except (TypeError, ValueError, RecursionError) as exc:
        raise ValueError(f"meta: not representable as JSON ({exc})") from None
    defaults = {key: None for key in META_KEYS}
    defaults.update(created=now(), version=FORMAT_VERSION)
    return {**defaults, **meta}


def _check(name: str, arr: np.ndarray, shape: tuple) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected a numeric array, got dtype {arr.dtype}")
    if arr.ndim != len(shape) or (len(shape) == 2 and arr.shape[1] != shape[1]):
        want = "(N, 3)" if len(shape) == 2 else "(N,)"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    arr = np.asarray(arr, dtype=np.float64)  # exact for float32 and integer input
    bad = ~np.isfinite(arr)
    if bad.any():
        i = _first(bad)
        raise ValueError(f"{name}[{i}]: not finite ({arr[i]})")
    return arr


def _check_direction(name: str, w: np.ndarray) -> None:
    norm = np.linalg.norm(w, axis=1)
    bad = np.abs(norm - 1.0) > UNIT_TOLERANCE
    if bad.any():
        i = _first(bad)
        raise ValueError(f"{name}[{i}]: not a unit vector (|{name}| = {norm[i]:.9g})")
    below = w[:, 2] <= 0
    if below.any():
        i = _first(below)
        raise ValueError(
            f"{name}[{i}]: at or below the horizon (z = {w[i, 2]:.9g}); drop such samples "
            "explicitly with Samples.above_horizon or load(..., drop_below_horizon=True)"
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Samples:
    """A validated set of BRDF measurement samples (see the module docstring).

    **Arguments:**

    - `wi`: `(N, 3)` unit light directions, local frame, above the horizon.
    - `wo`: `(N, 3)` unit viewer directions, local frame, above the horizon.
    - `value`: `(N, 3)` RGB BRDF values in 1/sr, cosine excluded, non-negative.
    - `weight`: `(N,)` non-negative solid-angle weights in sr².
    - `meta`: JSON-representable metadata (see `META_KEYS`).

    The arrays are stored as read-only float64 copies.
    """

    wi: np.ndarray
    wo: np.ndarray
    value: np.ndarray
    weight: np.ndarray
    meta: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        arrays = {
            "wi": _check("wi", self.wi, (None, 3)),
            "wo": _check("wo", self.wo, (None, 3)),
            "value": _check("value", self.value, (None, 3)),
            "weight": _check("weight", self.weight, (None,)),
        }
        n = len(arrays["wi"])
        for name, arr in arrays.items():
            if len(arr) != n:
                raise ValueError(f"{name}: has {len(arr)} samples, but wi has {n}")
        if n == 0:
            raise ValueError("wi: the sample set is empty")
        _check_direction("wi", arrays["wi"])
        _check_direction("wo", arrays["wo"])
        for name in ("value", "weight"):
            negative = arrays[name] < 0
            if negative.any():
                i = _first(negative)
                raise ValueError(f"{name}[{i}]: negative ({arrays[name][i]})")
        for name, arr in arrays.items():
            arr = np.array(arr, dtype=np.float64)  # own copy, then frozen
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "meta", _normalise_meta(self.meta))

    def __len__(self) -> int:
        return len(self.wi)

    @classmethod
    def above_horizon(cls, wi, wo, value, weight, meta=None) -> Samples:
        """Build `Samples` after dropping the pairs with `wi` or `wo` at or below the horizon.

        The one documented way to drop such pairs; the count is added to
        `meta["dropped"]["below_horizon"]` (every other validation still applies).
        """
        wi, wo = _check("wi", wi, (None, 3)), _check("wo", wo, (None, 3))
        keep = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        meta = dict(meta or {})
        dropped = dict(meta.get("dropped") or {})
        dropped["below_horizon"] = dropped.get("below_horizon", 0) + int((~keep).sum())
        meta["dropped"] = dropped
        return cls(wi[keep], wo[keep], np.asarray(value)[keep], np.asarray(weight)[keep], meta)


def save(samples: Samples, path: str | os.PathLike) -> Path:
    """Write `samples` to `path` (`.npz`), atomically. Returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(
            fh,
            **{name: getattr(samples, name) for name in _ARRAYS},
            meta=np.array(json.dumps(samples.meta, allow_nan=False)),
            format=np.array(FORMAT),
            version=np.array(FORMAT_VERSION),
        )
    return path


def _read_members(path: Path) -> dict:
    """The named members of the `.npz` at `path`, each size-checked before it is read."""
    with zipfile.ZipFile(path) as archive:
        present = {name: archive.getinfo(f"{name}.npy") for name in (*_ARRAYS, *_SMALL)
                   if f"{name}.npy" in archive.namelist()}
        small = sum(present[k].file_size for k in _SMALL if k in present)
        if small > MAX_META_BYTES:
            raise SamplesFileError(path, f"metadata members of {memory.format_size(small)}, "
                                         f"more than {memory.format_size(MAX_META_BYTES)}")
        arrays = sum(present[k].file_size for k in _ARRAYS if k in present)
        memory.check(LOAD_COPIES * arrays, f"reading {path} ({memory.format_size(arrays)} "
                                           "of sample arrays)")
        contents = {}
        for name, info in present.items():
            with archive.open(info) as member:
                contents[name] = np.lib.format.read_array(member, allow_pickle=False)
        return contents


def _scalar(path: Path, contents: dict, name: str, kinds: str):
    """The 0-d member `name` as a Python scalar, or a `SamplesFileError`."""
    value = contents[name]
    if value.shape != () or value.dtype.kind not in kinds:
        raise SamplesFileError(path, f"{name}: expected a single "
                                     f"{'integer' if 'i' in kinds else 'string'}, got an "
                                     f"array of shape {value.shape} and dtype {value.dtype}")
    return value.item()


def load(path: str | os.PathLike, drop_below_horizon: bool = False) -> Samples:
    """Read a samples file written by `save`.

    **Arguments:**

    - `path`: the `.npz` file.
    - `drop_below_horizon`: drop (and count, see `Samples.above_horizon`) pairs at or below
      the horizon instead of failing on them.

    Raises `SamplesFileError` (a `ValueError`) naming the file and what is wrong in it,
    `SamplesFileNotFound` when it does not exist, or `common.memory.MemoryLimitError` when
    its arrays cannot fit in memory.
    """
    path = Path(path)
    if not path.is_file():
        raise SamplesFileNotFound(path, "no such samples file")
    if path.stat().st_size == 0:
        raise SamplesFileError(path, "not a samples file (an empty file)")
    try:
        contents = _read_members(path)
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        if isinstance(exc, SamplesFileError | memory.MemoryLimitError):
            raise
        raise SamplesFileError(path, f"not a samples file ({type(exc).__name__}: {exc})") \
            from None
    if "format" not in contents or _scalar(path, contents, "format", "U") != FORMAT:
        raise SamplesFileError(path, f"not a samples file (no format tag {FORMAT!r})")
    missing = [key for key in (*_ARRAYS, "meta", "version") if key not in contents]
    if missing:
        raise SamplesFileError(path, f"missing array(s) {', '.join(missing)}")
    version = _scalar(path, contents, "version", "iu")
    if version > FORMAT_VERSION:
        raise SamplesFileError(
            path, f"format version {version} is newer than this reader's ({FORMAT_VERSION})"
        )
    try:
        meta = strict_json.loads(_scalar(path, contents, "meta", "U"))
    except ValueError as exc:
        raise SamplesFileError(path, f"meta: not valid JSON ({exc})") from None
    try:
        build = Samples.above_horizon if drop_below_horizon else Samples
        return build(*(contents[key] for key in _ARRAYS), meta)
    except ValueError as exc:
        raise SamplesFileError(path, str(exc)) from None
