#!/usr/bin/env bash
# Every test of the project, Rust and Python, from a clean checkout: builds the wheel
# into a fresh virtual environment (.venv-test), type-checks the Python package (mypy)
# and the core's stub (stubtest), checks the Rust style (rustfmt) and lints (clippy,
# warnings are errors, in the builds themselves), then runs the cargo tests and doctests
# of the core and of ilc-expr (the batch and lane ones again on the portable paths,
# ILC_PORTABLE=1, and ilc-expr's again built without its features), the embedding
# example, one pass of the criterion bench, and pytest (the expression and batch files
# again on the portable paths).
# Exits non-zero when anything fails.
set -euo pipefail
cd "$(dirname "$0")/.."
# Each stage's start, in seconds since this script began (where a slow CI spends its time).
stage() { echo "=== ${SECONDS}s: $*"; }
# The Rust test builds without incremental state and with line tables as their only debug
# information: a fresh clone compiles once, and backtraces still give file and line.
export CARGO_INCREMENTAL=0 CARGO_PROFILE_DEV_DEBUG=line-tables-only
# Clippy lints every crate of the workspace as it is compiled, warnings as errors: the
# wheel's build lints the three libraries, the test builds every target of the core and
# of ilc-expr (with and without its features). clippy-driver is the compiler of the
# workspace's crates (RUSTC_WORKSPACE_WRAPPER, as `cargo clippy` sets it, but for whole
# builds, not checks), so the dependency tree is compiled once per build instead of once
# more in check mode for clippy (125 + 26 s of 2 busy cores on the Xeon).
RUSTC_WORKSPACE_WRAPPER="$(command -v clippy-driver)" || { echo "clippy-driver not found (rustup component add clippy)" >&2; exit 1; }
export RUSTC_WORKSPACE_WRAPPER RUSTFLAGS="-D warnings"

stage "wheel into .venv-test"
python3 -m venv --clear .venv-test
. .venv-test/bin/activate
python -m pip install --quiet --upgrade pip
# The wheel built with 16 codegen units and no LTO: the same code (Rust's floating point
# does not depend on them), in much less time than the release profile's one unit and
# thin LTO, which the install command and the speed tables use.
CARGO_PROFILE_RELEASE_CODEGEN_UNITS=16 CARGO_PROFILE_RELEASE_LTO=false python -m pip install --quiet ".[test]"

# The Python types: the package (pyproject's [tool.mypy]) and the compiled core's stub
# against the installed module (a stub that drifts from the core fails here).
stage "type checks"
python -m mypy
python -m mypy.stubtest ilc._core

# The style of every Rust crate of the workspace (rustfmt.toml).
stage "rustfmt"
cargo fmt --all --check
# Every target (the criterion bench once, in its test mode), then the doctests, which
# --all-targets leaves out.
stage "cargo test (clippy-linted)"
cargo test --locked --all-targets
cargo test --locked --doc
# The portable paths (ILC_PORTABLE=1: no AVX2 code, no generated code; docs/performance.md),
# which other machines take, tested on this one too: the core's batch and lane tests
# again (built by the line above), and all of ilc-expr's built without its features.
stage "portable cargo tests"
ILC_PORTABLE=1 cargo test --locked -p ilc-core --lib -- batch:: trig:: plants::single_link_lanes
ILC_PORTABLE=1 cargo test --locked -p ilc-core --test core_batch
# (ilc-expr without Cranelift and the AVX2 encoder, its features off: built and linted too)
ILC_PORTABLE=1 cargo test --locked -p ilc-expr --no-default-features --all-targets
# The core must stay usable without Python and without a code generator: no pyo3 and no
# Cranelift anywhere in its dependency tree.
if cargo tree --locked -p ilc-core -e normal,build | grep -E -q "pyo3|cranelift"; then
    echo "ilc-core depends on pyo3 or Cranelift (cargo tree -p ilc-core)" >&2
    exit 1
fi
# The embedding example, in the test profile that `cargo test` has just built: no
# release build. (One pass of each criterion group, their checks of the numbers
# included, ran with --all-targets above.)
stage "embedded example"
cargo run --locked --example embedded_simulation

# pytest on every core (pytest-xdist), each test file on one worker (its module fixtures
# built once), with one BLAS thread per worker: two workers' busy-waiting OpenBLAS
# threads on two cores made the design tests three times slower.
stage "pytest"
OPENBLAS_NUM_THREADS=1 python -m pytest -p no:cacheprovider -n auto --dist loadfile --durations=10 tests
stage "portable pytest"
ILC_PORTABLE=1 python -m pytest -p no:cacheprovider -q tests/test_expression_plants.py tests/test_batch.py
stage "done"
