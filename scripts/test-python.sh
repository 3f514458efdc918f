#!/usr/bin/env bash
# The Python package's tests: builds the wheel with `pip install ./python` (maturin, the
# documented setup) into a venv of its own, then runs pytest on python/tests. The parity
# tests drive the `cppo` binary (built here) and compare its files bit for bit.
# Usage: scripts/test-python.sh [pytest args...]   (venv: target/python-venv, or $CPPO_VENV)
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$(realpath -m "${CPPO_VENV:-target/python-venv}")"
py="${PYTHON:-python3}"
if ! command -v "$py" >/dev/null || ! "$py" -c 'import sys; assert sys.version_info >= (3, 9)'; then
    echo "test-python: installing python3 (need >= 3.9)" >&2
    apt-get update -qq && apt-get install -y -qq python3 python3-venv python3-dev >/dev/null
    py=python3
fi
if [ ! -x "$venv/bin/python" ]; then
    "$py" -m venv "$venv" 2>/dev/null || {
        echo "test-python: installing python3-venv" >&2
        apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
        rm -rf "$venv"
        "$py" -m venv "$venv"
    }
fi
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q "maturin>=1.5,<2" numpy "gymnasium>=1.1" pytest
cargo build -p cppo-cli --locked
export CPPO_BIN="$PWD/target/debug/cppo"
"$venv/bin/python" -m pip install -q --force-reinstall --no-deps ./python
# Run from the tests folder so that `import cppo` is the installed wheel, not the source tree.
cd python/tests
set +e
"$venv/bin/python" -m pytest -q -p no:cacheprovider "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
    echo "test-python: pytest collected no tests" >&2
    exit 1
fi
exit "$rc"
