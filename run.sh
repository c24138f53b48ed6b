#!/usr/bin/env bash
# One entry point for set-up, the demo and the tests.
#   ./run.sh demo   set up (if needed) and run the main job
#   ./run.sh test   set up (if needed) and run the whole test suite, in up to 4 processes
#                   (pytest-xdist, one test file per process at a time: compiles run in
#                   parallel, a file's compiled functions stay shared; 13 -> 6.6 min on 2 cores)
#   ./run.sh bench  set up (if needed) and run every benchmark in sequence (--quick: their
#                   quick forms; --only NAME...: some of them), writing
#                   benchmarks/results/<commit>.json (benchmarks/suite.py)
# Set-up: a local virtual environment in .venv (created and reused), the package installed
# editable with its dev extra (reinstalled when pyproject.toml changes), and Debian's libllvm19
# for Mitsuba's llvm variants when running as root with apt and no libLLVM >= 16 is present.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}

have_llvm16() {  # any one of the patterns naming a file is enough
    local path
    for path in /usr/lib/*/libLLVM.so.1[6-9]* /usr/lib/*/libLLVM-1[6-9]*.so* \
                /usr/lib/*/libLLVM.so.[2-9][0-9]* /usr/lib/llvm-1[6-9]/lib/libLLVM*.so* \
                /usr/lib/llvm-[2-9][0-9]/lib/libLLVM*.so*; do
        [ -e "$path" ] && return 0
    done
    return 1
}

setup() {
    if ! have_llvm16 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "[setup] installing libllvm19 for Mitsuba's llvm_ad_rgb variant" >&2
        (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19) >&2 \
            || echo "[setup] could not install libllvm19; Mitsuba falls back to scalar_rgb" >&2
    fi
    if [ ! -x .venv/bin/python ]; then
        "$PY" -m venv .venv
        .venv/bin/pip install -q --upgrade pip >&2
    fi
    local stamp=.venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)
    if [ ! -f "$stamp" ]; then
        .venv/bin/pip install -q -e '.[dev]' >&2
        rm -f .venv/.installed-*
        touch "$stamp"
    fi
}

cmd=${1:-}
shift || true
case "$cmd" in
    demo) setup; exec .venv/bin/python -m renderer.compare.demo "$@" ;;
    test) setup; exec .venv/bin/python -m pytest -q -n auto --maxprocesses 4 --dist loadfile "$@" ;;
    bench) setup; exec .venv/bin/python benchmarks/suite.py "$@" ;;
    setup) setup ;;
    *) echo "usage: ./run.sh demo|test|bench|setup [args...]" >&2; exit 2 ;;
esac
