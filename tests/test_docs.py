"""The documentation site builds without a single warning (`mkdocs build --strict`).

Strict mode fails on broken links between pages, links to missing headings, cross-references
to API objects that do not exist, and modules that mkdocstrings cannot collect, so this test
keeps `docs/` and `mkdocs.yml` in step with the code. Skipped when the docs toolchain (the
`dev` extra: mkdocs, mkdocs-material, mkdocstrings[python]) is not installed.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOOLCHAIN = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python")
TIME_LIMIT_S = 900  # a hang guard only: the build takes 15 s idle and passed 60 s at load 7


def _missing() -> list[str]:
    missing = []
    for name in TOOLCHAIN:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:  # a parent package is absent
            found = False
        if not found:
            missing.append(name)
    return missing


@pytest.mark.skipif(bool(_missing()), reason=f"docs toolchain not installed: {_missing()}")
def test_mkdocs_build_strict(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
         "--config-file", str(ROOT / "mkdocs.yml"), "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIME_LIMIT_S,
    )
    assert proc.returncode == 0, (
        f"mkdocs build --strict failed (exit {proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    )
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "api" / "brdf" / "index.html").is_file()
