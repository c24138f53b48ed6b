"""MaterialX documents that a stage references, composed without the `usdMtlx` plugin.

usd-core has no file format for `.mtlx`, so a reference such as

```usda
def Material "M_Bishop" (prepend references = @./bishop.mtlx@</MaterialX/Materials/M_Bishop>) {}
```

composes to an empty material (USD prints `Cannot determine file format`). `compose(layer)`
walks the layer and every layer it reaches (sublayers, references, payloads, in every
variant), reads each referenced `.mtlx` document with the MaterialX package
(`common.mtlx.read_document`), translates it into an anonymous USD layer with the prims
`usdMtlx` would make (`common.mtlx.document_layer`: `/MaterialX/Materials/<name>` with the
shader on `outputs:mtlx:surface`), and points the reference at that layer
(`Sdf.Layer.UpdateCompositionAssetDependency`). The stage then composes the materials as a
MaterialX-enabled USD build would, and `renderer.usd.materials` reads them from the `mtlx`
render context.

**The edit is in memory.** The referencing layers are changed in USD's layer registry only
(never saved), for as long as something holds them. The translated layers are kept for the
process, keyed by the `.mtlx` file and its modification time, so an edited layer never
points at a released one, and a changed `.mtlx` file is read again on the next `compose`.

A document that cannot be read is named in a warning and its references stay unresolved
(the materials fall back to `displayColor`); a document that MaterialX's `validate()`
rejects is still translated, with its message in a warning; an input whose value does not
parse as its type (`value="red"` on a float) is left unset (its default applies) and named
in a warning with the document and the input's element path.
"""

from __future__ import annotations

import os
from pathlib import Path

from pxr import Sdf

from common import mtlx
from renderer.usd.util import WarningLog

MTLX_SUFFIX = ".mtlx"

_TRANSLATED: dict[str, tuple[float, Sdf.Layer, tuple[str, ...]]] = {}
"""`.mtlx` path -> (mtime, translated layer, the inputs it could not translate)."""
_ORIGIN: dict[str, str] = {}  # translated layer identifier -> .mtlx path


def is_materialx(asset_path: str) -> bool:
    """Whether an authored asset path names a MaterialX document."""
    return asset_path.split(":SDF_FORMAT_ARGS:")[0].lower().endswith(MTLX_SUFFIX)


def compose(root: Sdf.Layer, log: WarningLog) -> list[Sdf.Layer]:
    """Point every `.mtlx` reference reachable from `root` at its translation (see the
    module docstring); returns the layers visited, to be held until a stage holds them."""
    visited: dict[str, Sdf.Layer] = {}
    pending = [root]
    while pending:
        layer = pending.pop()
        if layer.identifier in visited:
            continue
        visited[layer.identifier] = layer
        for asset in layer.GetCompositionAssetDependencies():
            source = _ORIGIN.get(asset)
            if source is None and is_materialx(asset):
                source = layer.ComputeAbsolutePath(asset.split(":SDF_FORMAT_ARGS:")[0])
            if source is not None:
                translated = _translation(source, layer.identifier, log)
                if translated is not None and translated.identifier != asset:
                    layer.UpdateCompositionAssetDependency(asset, translated.identifier)
                continue
            child = _open(layer, asset)
            if child is not None:
                pending.append(child)
    return list(visited.values())


def _open(layer: Sdf.Layer, asset: str) -> Sdf.Layer | None:
    path = layer.ComputeAbsolutePath(asset)
    try:
        return Sdf.Layer.FindOrOpen(path)
    except Exception:  # noqa: BLE001 - an unreadable layer is USD's to report at composition
        return None


def _translation(path: str, referrer: str, log: WarningLog) -> Sdf.Layer | None:
    """The translated layer of the `.mtlx` file `path`, read now or from the cache."""
    try:
        mtime = os.stat(path).st_mtime
    except OSError:
        log.add(f"MaterialX document {path} does not exist; its materials are not loaded",
                referrer)
        return None
    cached = _TRANSLATED.get(path)
    if cached is not None and cached[0] == mtime:
        _report(path, cached[2], log)
        return cached[1]
    try:
        doc = mtlx.read_document(path)
    except mtlx.MaterialXError as exc:
        log.add(f"{exc}; its materials are not loaded", referrer)
        return None
    ok, message = mtlx.validate(doc)
    if not ok:
        log.add(f"MaterialX document {Path(path).name} does not validate "
                f"({message.splitlines()[0]}); read as it is", path)
    problems: list[str] = []
    layer = mtlx.document_layer(doc, problems=problems)
    problems = list(dict.fromkeys(problems))  # an input met by both passes is one problem
    _TRANSLATED[path] = (mtime, layer, tuple(problems))
    _ORIGIN[layer.identifier] = path
    _report(path, problems, log)
    return layer


def _report(path: str, problems, log: WarningLog) -> None:
    """One warning per input of the document `path` that could not be translated."""
    for problem in problems:
        log.add(f"MaterialX document {path}: {problem}", path)
