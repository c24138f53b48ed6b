"""Every third-party package the project imports is declared in `pyproject.toml`.

The check reads the source, not the installed environment's luck: it collects the absolute
imports of every module (the top-level name of `import a.b` and `from a.b import c`, inside
functions too), drops the standard library and the project's own modules, maps each name to
the distributions that install it (from the installed distributions' file lists, so that a
compiled module such as `OpenEXR` is found as well as a package), and asserts that one of them
is declared: in `dependencies` for the packages, the benchmarks and the scenes, in
`dependencies` or the `dev` extra for the tests.
"""

from __future__ import annotations

import ast
import functools
import importlib.metadata
import inspect
import re
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = {"brdf", "common", "fitting", "renderer"}
RUNTIME_TREES = ("brdf", "common", "fitting", "renderer", "benchmarks", "scenes")


def canonical(name: str) -> str:
    """A distribution name normalised as PEP 503 does (`Pillow` -> `pillow`)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def declared(extra: str | None = None) -> set[str]:
    """The canonical names of `pyproject.toml`'s `dependencies` (and of an optional extra)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    requirements = list(project["dependencies"])
    if extra is not None:
        requirements += project["optional-dependencies"][extra]
    return {canonical(re.match(r"[A-Za-z0-9._-]+", r).group()) for r in requirements}


@functools.cache
def distributions_of(module: str) -> frozenset[str]:
    """The canonical names of the installed distributions that provide the top-level
    importable `module`: from the distributions' declared and inferred top-level names
    (`importlib.metadata.packages_distributions`), else from their file lists, which also
    hold compiled extension modules such as `OpenEXR` (read for those alone, the
    distribution of the module's name first: every file list takes tens of seconds)."""
    found = importlib.metadata.packages_distributions().get(module)
    if found:
        return frozenset(canonical(d) for d in found)
    dists = sorted(importlib.metadata.distributions(),  # the namesake first
                   key=lambda d: canonical(d.metadata["Name"]) != canonical(module))
    for dist in dists:
        if any(len(f.parts) == 1 and inspect.getmodulename(f.name) == module
               for f in dist.files or ()):
            return frozenset({canonical(dist.metadata["Name"])})
    return frozenset()


BENCHMARK_MODULES = frozenset(p.stem for p in (ROOT / "benchmarks").glob("*.py"))
"""The benchmark scripts and their helpers, which tests import by name (`conditions`)."""


def third_party_imports(path: Path) -> set[str]:
    """Top-level names of the absolute imports in `path` that are neither the standard
    library, the project's packages, modules next to it (`conftest`, `bench_raycast`), nor
    the benchmarks' modules."""
    local = {p.stem for p in path.parent.glob("*.py")} | BENCHMARK_MODULES
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module.split(".")[0])
    return {n for n in names
            if n not in sys.stdlib_module_names and n not in PROJECT and n not in local}


def undeclared(trees, allowed: set[str]) -> list[str]:
    problems = []
    for tree in trees:
        for path in sorted((ROOT / tree).rglob("*.py")):
            for name in sorted(third_party_imports(path)):
                dists = distributions_of(name)
                where = path.relative_to(ROOT)
                if not dists:
                    problems.append(f"{where}: imports {name!r}, which no installed "
                                    f"distribution provides")
                elif not dists & allowed:
                    problems.append(f"{where}: imports {name!r} from {sorted(dists)}, "
                                    f"not declared")
    return problems


def test_the_check_sees_an_undeclared_import(tmp_path):
    """The check itself can fail: an import of a package that is installed but not declared
    (pytest, declared only in the `dev` extra) is reported."""
    module = tmp_path / "uses_pytest.py"
    module.write_text("def f():\n    import pytest.mark\n    from json import dumps\n")
    assert third_party_imports(module) == {"pytest"}
    assert "pytest" in distributions_of("_pytest") | distributions_of("pytest")
    assert "openexr" in distributions_of("OpenEXR")  # a compiled module, from the file lists
    assert "pytest" not in declared()


@pytest.mark.parametrize("trees, extra", [(RUNTIME_TREES, None), (("tests",), "dev")],
                         ids=["packages-benchmarks-scenes", "tests"])
def test_every_import_is_declared(trees, extra):
    problems = undeclared(trees, declared(extra))
    assert not problems, "\n".join(problems)


USD_READERS = ("renderer/usd/", "fitting/usd_export.py", "renderer/inverse/layer.py",
               "renderer/compare/cache.py", "common/mtlx.py")
"""The modules that may import `pxr`: the USD readers, the layer writers, the stage
fingerprint, and `common.mtlx` (MaterialX documents into USD shader networks)."""


def test_only_the_usd_readers_and_writers_import_pxr():
    """After `renderer.usd` has built the `Scene` no module sees a USD stage (DESIGN.md):
    no integrator, unit of work or render function imports `pxr`."""
    importers = []
    for tree in ("brdf", "common", "fitting", "renderer"):
        for path in sorted((ROOT / tree).rglob("*.py")):
            where = path.relative_to(ROOT).as_posix()
            if "pxr" in third_party_imports(path) and not where.startswith(USD_READERS):
                importers.append(where)
    assert not importers, f"modules outside the USD readers that import pxr: {importers}"
