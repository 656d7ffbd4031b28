#!/usr/bin/env bash
# Every test of the project, Rust and Python, from a clean checkout: builds the wheel
# into a fresh virtual environment (.venv-test), type-checks the Python package (mypy)
# and the core's stub (stubtest), checks the Rust style (rustfmt) and lints (clippy,
# warnings are errors), then runs the core's cargo tests and doctests (the expression
# and batch ones also on the portable paths, ILC_PORTABLE=1), the embedding example, one
# pass of the criterion bench, and pytest (the expression and batch files again on the
# portable paths).
# Exits non-zero when anything fails.
set -euo pipefail
cd "$(dirname "$0")/.."

python3 -m venv --clear .venv-test
. .venv-test/bin/activate
python -m pip install --quiet --upgrade pip
python -m pip install --quiet ".[test]"

# The Python types: the package (pyproject's [tool.mypy]) and the compiled core's stub
# against the installed module (a stub that drifts from the core fails here).
python -m mypy
python -m mypy.stubtest ilc._core

# Style and lints of every Rust crate of the workspace (rustfmt.toml; no clippy warning).
cargo fmt --all --check
cargo clippy --locked --workspace --all-targets -- -D warnings
cargo test --locked
# The portable paths (ILC_PORTABLE=1: no AVX2 code, no generated code; docs/performance.md),
# which other machines take, tested on this one too: the expression, batch and lane tests
# again (the test binaries are built by the line above).
ILC_PORTABLE=1 cargo test --locked --lib -- expr:: batch:: trig:: plants::single_link_lanes
ILC_PORTABLE=1 cargo test --locked --test core_expr --test core_batch
# The core must stay usable without Python: no pyo3 anywhere in its dependency tree.
if cargo tree --locked -p ilc-core -e normal,build | grep -q pyo3; then
    echo "ilc-core depends on pyo3 (cargo tree -p ilc-core)" >&2
    exit 1
fi
cargo run --locked --release --example embedded_simulation
cargo bench --locked --bench rollout -- --test

python -m pytest -p no:cacheprovider tests
ILC_PORTABLE=1 python -m pytest -p no:cacheprovider -q tests/test_expression_plants.py tests/test_batch.py
