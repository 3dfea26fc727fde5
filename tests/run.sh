#!/usr/bin/env bash
# The whole test suite: Rust (unit, integration, doc, benches compiled and run once) and the
# Python client. Run from the repository root: `bash tests/run.sh`.
set -euo pipefail
cd "$(dirname "$0")/.."

# The layering (docs/architecture.md): the numeric core builds without the daemon feature, so
# it cannot import tokio or Zenoh. Then lints, as errors, over every target.
cargo check --no-default-features --all-targets
cargo clippy --all-targets -- -D warnings
cargo test --all-targets
cargo test --doc

# Fuzzing, bounded (docs/fuzzing.md): every decoder's target for a fixed number of inputs from
# the committed seeds, with a fixed seed; a crash or a broken invariant fails the suite. Built
# in fuzz/target, never the root's target dir (other flags), after the root build is done.
# Before the Python tests, so that pytest's summary stays the suite's closing line.
bash fuzz/run.sh bounded

# Python: the client (unit, loopback and end-to-end against the daemon binary) and the checks
# of deploy/. .ci/run makes the venv; a fresh checkout gets one here.
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv && .venv/bin/pip install -q -e 'clients/python[test]'
fi
cargo build --bin envdrift
ENVDRIFT_BIN="${ENVDRIFT_BIN:-${CARGO_TARGET_DIR:-$PWD/target}/debug/envdrift}" PATH="$PWD/.venv/bin:$PATH" \
    .venv/bin/python -m pytest clients/python/tests deploy/tests
