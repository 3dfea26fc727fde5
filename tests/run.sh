#!/usr/bin/env bash
# The whole test suite: Rust (unit, integration, doc, benches compiled and run once) and the
# Python client. Run from the repository root: `bash tests/run.sh`.
set -euo pipefail
cd "$(dirname "$0")/.."

# The layers (docs/architecture.md) are crates, and each builds on its own with only its own
# dependencies, so an import that runs upward is a build error. The core's tree holds none of
# the daemon's, the CLI's or the report's crates; the binary builds without the daemon too.
for crate in envdrift-core envdrift-offline envdrift-daemon envdrift-publisher; do
    cargo check -p "$crate" --all-targets
done
forbidden='^(tokio|zenoh|axum|hyper|clap|indicatif|plotters|prometheus-client|tracing) '
if cargo tree -p envdrift-core -e normal --prefix none | grep -E "$forbidden"; then
    echo "envdrift-core depends on a crate of the daemon, the CLI or the report (above)" >&2
    exit 1
fi
cargo check --no-default-features --all-targets
# Lints, as errors, over every target of every crate; then the tests (the layout's own check,
# tests/architecture.rs, among them).
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace --all-targets
cargo test --workspace --doc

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
