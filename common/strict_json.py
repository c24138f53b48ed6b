"""JSON that strict parsers accept: non-finite numbers as `null`, with a record of what they were.

The JSON standard (RFC 8259) has no infinity or NaN; Python's `json` writes `Infinity` and
`NaN` unless told not to, and strict parsers (JavaScript's `JSON.parse`, `jq`, Rust's
`serde_json`) reject them. `strict(value, "", record)` replaces every non-finite float of a
tree of dicts and lists by None and records where it was, as a JSON Pointer (RFC 6901:
`/uncertainty/ggx.alpha`, list entries by index), and what it was (`"inf"`, `"-inf"`,
`"nan"`) in `record`; `restore(value, record)` puts them back.

```python
record = {}
text = json.dumps({**strict(data, "", record), "nonfinite": record}, allow_nan=False)
```

`loads(text)` reads JSON that came from a user's file: it refuses (`ValueError`) text that is
not JSON and values nested deeper than `MAX_DEPTH` levels, which Python's recursive parser,
writer and `strict` cannot hold (a `RecursionError` would otherwise escape far from the file).
"""

from __future__ import annotations

import json
import math

import numpy as np

MAX_DEPTH = 64
"""The deepest nesting of lists and objects `loads` accepts (metadata needs a handful)."""


def loads(text: str | bytes, max_depth: int = MAX_DEPTH):
    """`json.loads(text)`, refusing with `ValueError` invalid JSON and values nested deeper
    than `max_depth` (module docstring)."""
    try:
        value = json.loads(text)
    except RecursionError:
        raise ValueError(f"JSON nested deeper than {max_depth} levels") from None
    stack = [(value, 1)]
    while stack:
        node, depth = stack.pop()
        children = node.values() if isinstance(node, dict) else node \
            if isinstance(node, list) else ()
        if children and depth > max_depth:
            raise ValueError(f"JSON nested deeper than {max_depth} levels")
        stack.extend((child, depth + 1) for child in children)
    return value


def _name(x: float) -> str:
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _escape(key) -> str:
    return str(key).replace("~", "~0").replace("/", "~1")


def _unescape(token: str) -> str:
    return token.replace("~1", "/").replace("~0", "~")


def strict(value, path: str = "", nonfinite: dict | None = None):
    """`value` (dicts, lists, numbers; NumPy scalars become Python numbers) with every
    non-finite float replaced by None, its JSON Pointer (under `path`) and value recorded in
    `nonfinite`."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, dict):
        return {k: strict(v, f"{path}/{_escape(k)}", nonfinite) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v, f"{path}/{i}", nonfinite) for i, v in enumerate(value)]
    if isinstance(value, float) and not math.isfinite(value):
        if nonfinite is not None:
            nonfinite[path] = _name(value)
        return None
    return value


def restore(value, nonfinite: dict):
    """Undo `strict`: put the recorded non-finite values back at their JSON Pointers."""
    for pointer, name in nonfinite.items():
        *parents, last = (_unescape(t) for t in pointer.split("/")[1:])
        node = value
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[int(last) if isinstance(node, list) else last] = float(name)
    return value
