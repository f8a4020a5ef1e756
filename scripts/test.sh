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
# Compare mode: a small simulated bundle, its ground truth, and an unrelated material.
sim="$(mktemp -d)"
cargo run -q -p lamina-native --profile test --locked -- simulate --material example:leaf --rig paper \
  --resolution 96x80 --texture-resolution 64 --spp 16 --out "$sim/sim.lamina" --truth "$sim/truth.laminamat"
cargo run -q -p lamina-native --profile test --locked -- simulate --material example:paper --model basic \
  --rig paper --resolution 8x8 --texture-resolution 32 --spp 1 --out "$sim/paper.lamina" \
  --truth "$sim/paper.laminamat"
(cd www && LAMINA_DEMO_REF="$ref" LAMINA_SIM_BUNDLE="$sim/sim.lamina" LAMINA_SIM_TRUTH="$sim/truth.laminamat" \
  LAMINA_OTHER_MAT="$sim/paper.laminamat" node --test e2e/)
echo "== glTF export of the simulated truth, checked by the Khronos glTF validator"
cargo run -q -p lamina-native --profile test --locked -- export "$sim/truth.laminamat" --gltf "$sim/truth.glb" --table-nodes 4
(cd www && LAMINA_GLB="$sim/truth.glb" node --test e2e/gltf.test.mjs)
