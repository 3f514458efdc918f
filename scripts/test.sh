#!/usr/bin/env bash
# Every test of the project: Rust (unit, integration, doc), then the Python package and the
# exported C code. The README's test command; `.ci/run` runs it, plus fmt, clippy and Slurm.
# Each part installs what it needs (a venv of its own, Debian packages) and fails loudly.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --locked
scripts/test-c.sh
scripts/test-python.sh
