"""Shared helpers: the `cppo` binary (built by scripts/test-python.sh, or CPPO_BIN)."""

import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def cppo_bin() -> str:
    """The cppo command-line binary; a missing binary is a failure, not a skip."""
    path = os.environ.get("CPPO_BIN") or str(ROOT / "target" / "debug" / "cppo")
    assert os.path.isfile(path), (
        f"the cppo binary {path} is missing: build it with `cargo build -p cppo-cli` "
        "or set CPPO_BIN (scripts/test-python.sh does)")
    return path


def run(cmd, **kw):
    """Runs a command that must succeed; its output is in the assertion message otherwise."""
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert p.returncode == 0, f"{cmd} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}"
    return p
