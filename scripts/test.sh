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
echo "== docs (broken or private intra-doc links are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked -q
echo "== core for wasm32-unknown-unknown"
cargo build -p lamina-core --no-default-features --target wasm32-unknown-unknown --locked
cargo build -p lamina-web --target wasm32-unknown-unknown --locked
echo "== tests"
cargo test --workspace --locked
echo "== web: wasm-bindgen-test in headless Chromium (the page's bindings; the fit API in a dedicated worker)"
(cd web && CHROMEDRIVER=/usr/bin/chromedriver WASM_BINDGEN_TEST_TIMEOUT=300 \
  CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUNNER=wasm-bindgen-test-runner \
  cargo test -p lamina-web --target wasm32-unknown-unknown --locked --test wasm --test fit_worker)
echo "== web: page build and end-to-end tests (WebGPU on SwiftShader, WebGL2)"
cargo xtask www
ref="$(mktemp -d)/demo-basic-400x300.rgba"
cargo run -q -p lamina-web --profile test --locked --example render_demo -- basic 400 300 "$ref"
# Compare mode: a small simulated bundle, its ground truth, and an unrelated material; a
# basic-model bundle (the basic model renders exactly: a tight check).
sim="$(mktemp -d)"
lamina() { cargo run -q -p lamina-native --profile test --locked -- "$@"; }
lamina simulate --material example:leaf --rig paper --resolution 96x80 --texture-resolution 64 --spp 16 \
  --out "$sim/sim.lamina" --truth "$sim/truth.laminamat"
lamina simulate --material example:paper --model basic --rig paper --resolution 8x8 --texture-resolution 32 \
  --spp 1 --out "$sim/paper.lamina" --truth "$sim/paper.laminamat"
lamina simulate --material example:leaf --model basic --rig paper --resolution 96x80 --texture-resolution 64 \
  --spp 16 --seed 3 --noise 0.02 --out "$sim/basic.lamina" --truth "$sim/basic.laminamat"
# `lamina render` of the captures the e2e test compares (front camera, front- and back-lit),
# with the bundles' photos and masks as raw floats for node (web/examples/capture_ref.rs).
# Layered: another seed than the page's (1), so the check is statistical; basic: the same
# seed and spp as the page, so the renders must agree to rounding.
mkdir -p "$sim/ref"
for spec in "sim truth front0 f0 64 2" "sim truth front0 b0 64 2" "basic basic front0 f0 4 1"; do
  read -r b m cam light spp seed <<<"$spec"
  lamina render --material "$sim/$m.laminamat" --bundle "$sim/$b.lamina" --camera "$cam" --light "$light" \
    --spp "$spp" --seed "$seed" --out "$sim/ref/${b}_${cam}_${light}.exr"
  cargo run -q -p lamina-web --profile test --locked --example capture_ref -- "$sim/$b.lamina" "$cam" "$light" \
    "$sim/ref/${b}_${cam}_${light}.exr" "$spp" "$seed" "$sim/ref/${b}_${cam}_${light}.bin"
done
(cd www && LAMINA_DEMO_REF="$ref" LAMINA_SIM_BUNDLE="$sim/sim.lamina" LAMINA_SIM_TRUTH="$sim/truth.laminamat" \
  LAMINA_OTHER_MAT="$sim/paper.laminamat" LAMINA_BASIC_BUNDLE="$sim/basic.lamina" \
  LAMINA_BASIC_TRUTH="$sim/basic.laminamat" LAMINA_RENDER_REFS="$sim/ref" node --test e2e/viewer.test.mjs)
echo "== glTF export of the simulated truth, checked by the Khronos glTF validator"
cargo run -q -p lamina-native --profile test --locked -- export "$sim/truth.laminamat" --gltf "$sim/truth.glb" --table-nodes 4
(cd www && LAMINA_GLB="$sim/truth.glb" node --test e2e/gltf.test.mjs)
echo "== web: fits in Web Workers (WebGL2 tier only: the fit is wasm on the CPU, the tier only changes the viewer)"
# A layered leaf seen by the paper rig with two lights held out, and the same leaf's basic
# example (its shape is the bundle's) as the material to refine.
lamina simulate --material example:leaf --rig paper --resolution 96x80 --texture-resolution 32 --spp 16 \
  --holdout f2,b1 --out "$sim/fit.lamina"
lamina simulate --material example:leaf --model basic --rig paper --resolution 8x8 --texture-resolution 32 \
  --spp 1 --out "$sim/fit-start-sim.lamina" --truth "$sim/fit-start.laminamat"
# Every capture held out: nothing to fit (the workers' error must reach the page).
lamina simulate --material example:leaf --rig paper --resolution 8x8 --texture-resolution 32 --spp 1 \
  --holdout front0,front1,front2,back0 --out "$sim/fit-heldout.lamina"
mkdir -p "$sim/fit-out"
(cd www && LAMINA_FIT_BUNDLE="$sim/fit.lamina" LAMINA_FIT_MATERIAL="$sim/fit-start.laminamat" \
  LAMINA_HELDOUT_BUNDLE="$sim/fit-heldout.lamina" LAMINA_FIT_OUT="$sim/fit-out" node --test e2e/fit.test.mjs)
lamina validate "$sim/fit-out/refined.laminamat"
(cd www && LAMINA_GLB="$sim/fit-out/refined.glb" node --test e2e/gltf.test.mjs)
