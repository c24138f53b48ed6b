"""Output paths checked before the work starts: no output destroys an input or another output.

A command that reads some files and writes others calls `check_outputs` with every path it
will write (named as the user gave them: `-o`, `--usd`, `PNG preview`), derived names
included (`<stem>.fitted.exr` beside `-o`, the files of a `--report` directory), and every
file it reads, before reading a byte, and it raises `OutputPathError` when

- an output is one of the inputs (the same path, or the same file through a symbolic link,
  a linked directory above it, or a hard link),
- an input lies inside a directory the command owns (`owned`: a cache, a scene's folder of
  renders, whose file names the command chooses as it goes),
- two outputs are the same file (`render -o x.png`: the EXR and its PNG preview),
- an output is an existing directory, or the directory it goes in neither exists nor is one
  the command creates (`directories`, `owned`),
- an output directory (`--report DIR`) exists and is not a directory.

```python
from common.outputs import check_outputs
check_outputs({"-o": Path("fits.json"), "--usd": Path("in.npz")}, inputs=[Path("in.npz")])
# OutputPathError: --usd in.npz is the input in.npz; refusing to overwrite an input
check_outputs({"--report (target.exr)": Path("r/target.exr")}, inputs=[Path("r/target.exr")],
              directories={"--report": Path("r")})
# OutputPathError: --report (target.exr) r/target.exr is the input r/target.exr; ...
```
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path


class OutputPathError(ValueError):
    """An output path that would destroy an input or another output, or cannot be written."""


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether `a` and `b` name the same file: the same absolute path after resolving links,
    or (both existing) the same inode."""
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _inside(path: Path, directory: Path) -> bool:
    """Whether `path` (resolved) lies in `directory` (resolved) or below it."""
    return path.resolve().is_relative_to(directory.resolve())


def check_outputs(
    outputs: Mapping[str, str | os.PathLike | None],
    inputs: Iterable[str | os.PathLike] = (),
    directories: Mapping[str, str | os.PathLike | None] | None = None,
    owned: Mapping[str, str | os.PathLike | None] | None = None,
) -> None:
    """Raise `OutputPathError` for the first output that cannot be written safely (module
    docstring).

    **Arguments:**

    - `outputs`: files to write, by the name of the option that gave them (None: not
      written); derived files by a name that says which option they derive from
      (`"--output (fitted render)"`).
    - `inputs`: files the command reads.
    - `directories`: directories to write into (created if missing), by option name.
    - `owned`: directories the command creates and fills with files of its own naming
      (created if missing); no input may lie inside one.
    """
    files = {name: Path(p) for name, p in outputs.items() if p is not None}
    inputs = [Path(p) for p in inputs]
    folders = {name: Path(p) for name, p in (directories or {}).items() if p is not None}
    own = {name: Path(p) for name, p in (owned or {}).items() if p is not None}
    for name, path in {**folders, **own}.items():
        if path.exists() and not path.is_dir():
            raise OutputPathError(f"{name} {path} exists and is not a directory")
    created = [*folders.values(), *own.values()]
    for name, path in files.items():
        if path.is_dir():
            raise OutputPathError(f"{name} {path} is a directory; give a file name")
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir() and not any(_inside(parent, d) for d in created):
            raise OutputPathError(f"{name} {path}: directory {parent} does not exist")
        for source in inputs:
            if same_file(path, source):
                raise OutputPathError(
                    f"{name} {path} is the input {source}; refusing to overwrite an input"
                )
    for name, directory in own.items():
        for source in inputs:
            if _inside(source, directory):
                raise OutputPathError(
                    f"{name} {directory} would hold the command's own files, and the input "
                    f"{source} is inside it; choose another directory"
                )
    names = list(files)
    for i, first in enumerate(names):
        for second in names[i + 1 :]:
            if same_file(files[first], files[second]):
                raise OutputPathError(
                    f"{first} {files[first]} and {second} {files[second]} are the same file; "
                    "one would overwrite the other"
                )
