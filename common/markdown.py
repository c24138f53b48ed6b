"""Text from a user's files made inert in a Markdown page: `escape(value)`.

A report's Markdown is read in viewers that render it as HTML (GitHub, mkdocs, editors), and
Markdown passes raw HTML through: a file named `"><img src=x onerror=alert(1)>.csv` would be a
live element. `escape` turns `&`, `<`, `>` and `"` into HTML entities (no tag, no attribute can
start), puts a backslash before every other character Markdown gives a meaning to (emphasis,
code, links and images, headings, lists, tables: ``\\ ` * _ { } [ ] ( ) # + - ! | ~``), and
turns line breaks into spaces (a value stays in its table cell). What the report writes itself
(its tables, headings, picture links) is not escaped.

```python
from common.markdown import escape
escape('"><img src=x onerror=alert(1)>.csv')
# '&quot;&gt;&lt;img src=x onerror=alert\\(1\\)&gt;.csv'
```
"""

from __future__ import annotations

import html
import re

_SPECIAL = re.compile(r"([\\`*_{}\[\]()#+\-!|~])")


def escape(value) -> str:
    """`str(value)` as literal Markdown text (module docstring)."""
    text = html.escape(str(value), quote=True).replace("&#x27;", "'")
    return _SPECIAL.sub(r"\\\1", " ".join(text.splitlines()))
