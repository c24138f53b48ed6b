"""Console entry points that end without tearing the interpreter down.

A command that has imported JAX, numba and usd-core spends 0.7-0.9 s after its last line in
the interpreter's finalisation on the 2-core machine (XLA's executables and clients, LLVM's
JIT engines and every module's objects freed one by one; `docs/benchmarks.md`), a seventh of
a radiosity render. Once the command has returned, `run` does what an exit must still do and
skips the rest:

1. the `atexit` handlers run (temporary folders, Dask clients, `weakref.finalize`
   callbacks, logging);
2. the standard streams are flushed;
3. the process leaves with `os._exit` and the command's exit status (`SystemExit`'s code:
   None is 0, a message is printed to standard error and gives 1, as the interpreter does).

Files the command writes are closed by the command itself (`common.atomic`, context
managers), and the commands finish their threads' work before they return, so nothing is
lost that the finalisation would have written. An exception other than `SystemExit`
(a crash, Ctrl-C) takes the interpreter's own way out, with its traceback.
"""

from __future__ import annotations

import atexit
import os
import sys
from collections.abc import Callable
from typing import NoReturn


def exit_status(code) -> int:
    """The process exit status of `SystemExit(code)`, as the interpreter maps it (a
    message is printed to standard error)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def run(command: Callable[[], object]) -> NoReturn:
    """Run `command` (a Typer application) and exit as the module docstring says."""
    try:
        command()
        status = 0
    except SystemExit as exc:
        status = exit_status(exc.code)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing left to write
            pass
    os._exit(status)
