#!/usr/bin/env bash
# The whole test suite, as a newcomer runs it on a fresh machine and as CI runs it
# (.ci/run calls exactly this). Installs what it needs first; safe to rerun.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/install-deps.sh

echo "== format"
cargo fmt --all -- --check
echo "== clippy"
cargo clippy --workspace --all-targets --locked -- -D warnings
echo "== core for wasm32-unknown-unknown"
cargo build -p lamina-core --no-default-features --target wasm32-unknown-unknown --locked
cargo build -p lamina-web --target wasm32-unknown-unknown --locked
echo "== tests"
cargo test --workspace --locked
