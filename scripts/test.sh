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
echo "== web: wasm-bindgen-test in headless Chromium"
(cd web && CHROMEDRIVER=/usr/bin/chromedriver WASM_BINDGEN_TEST_TIMEOUT=300 \
  CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUNNER=wasm-bindgen-test-runner \
  cargo test -p lamina-web --target wasm32-unknown-unknown --locked --test wasm)
echo "== web: page build and end-to-end tests (WebGPU on SwiftShader, WebGL2)"
cargo xtask www
ref="$(mktemp -d)/demo-basic-400x300.rgba"
cargo run -q -p lamina-web --profile test --locked --example render_demo -- basic 400 300 "$ref"
(cd www && LAMINA_DEMO_REF="$ref" node --test e2e/)
