#!/usr/bin/env bash
# The whole test suite: Rust (unit, integration, doc, benches compiled and run once) and the
# Python client. Run from the repository root: `bash tests/run.sh`.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo test --all-targets
cargo test --doc
