"""Progress that fits where it is shown: a bar on a terminal, one line per stage elsewhere.

Every command reports its long stages through `progress_bar`. Where the stream (default
`sys.stderr`, looked up when the bar is made) is a terminal, it is a `tqdm` bar, redrawn in
place with carriage returns. Where it is a file or a pipe (a log, CI), a redrawn bar would
write hundreds of carriage-return updates, so nothing is written while the stage runs and
one line is written when it ends: `desc: 12/12 chunks in 3.41 s` (with the last postfix, if
any). A stage of labelled steps (`step(label)`) writes one line per step with its time in
place of the bar's postfix. `enabled=False` writes nothing anywhere.

```python
with progress_bar(total=len(items), desc="fits", unit="fit") as bar:
    for item in items:
        ...
        bar.update()
```
"""

from __future__ import annotations

import sys
import time

from tqdm.auto import tqdm


def is_terminal(stream) -> bool:
    """Whether `stream` is an interactive terminal."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except ValueError:  # a closed stream
        return False


class StageLines:
    """The piped form of a bar (module docstring): the same methods as the `tqdm` calls the
    project makes (`update`, `set_postfix`, `set_postfix_str`, `close`), and `step`;
    `live` is False: nothing is redrawn while the stage runs."""

    live = False

    def __init__(self, stream, desc: str, total: int | None, unit: str, enabled: bool = True):
        self.stream, self.desc, self.total, self.unit = stream, desc, total, unit
        self.enabled, self.n, self.postfix = enabled, 0, ""
        self.start = self.last = time.perf_counter()
        self.closed = False

    def _write(self, text: str) -> None:
        if self.enabled:
            self.stream.write(text + "\n")
            self.stream.flush()

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kwargs) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = str(s)

    def step(self, label: str) -> None:
        """One finished step of the stage: a line with its label and seconds."""
        now = time.perf_counter()
        self.n += 1
        self._write(f"{self.desc}: {label} ({now - self.last:.2f} s)")
        self.last = now

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        count = f"{self.n}/{self.total}" if self.total is not None else f"{self.n}"
        extra = f" ({self.postfix})" if self.postfix else ""
        self._write(f"{self.desc}: {count} {self.unit} in "
                    f"{time.perf_counter() - self.start:.2f} s{extra}")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class _TerminalBar(tqdm):
    """A `tqdm` bar with `step(label)`: the label as its postfix, and one more done; `live`:
    it is redrawn while the stage runs."""

    live = True

    def step(self, label: str) -> None:
        self.set_postfix_str(label[-60:], refresh=False)
        self.update()


def progress_bar(*, desc: str, total: int | None = None, unit: str = "it",
                 enabled: bool = True, leave: bool = True, stream=None):
    """A progress bar for one stage (module docstring): `tqdm` on a terminal, else one line
    when the stage ends; use it as a context manager.

    **Arguments:** `desc` (the stage's name), `total` (steps, None if unknown), `unit`,
    `enabled` (False: silent), `leave` (keep a terminal bar when done), `stream` (default
    `sys.stderr` now).
    """
    stream = sys.stderr if stream is None else stream
    if enabled and is_terminal(stream):
        # disable=False: the choice is made here (tqdm's TQDM_DISABLE would override it).
        return _TerminalBar(total=total, desc=desc, unit=unit, leave=leave, file=stream,
                            disable=False)
    return StageLines(stream, desc, total, unit, enabled=enabled)
