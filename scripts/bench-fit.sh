#!/usr/bin/env bash
# Full-size fitting runs for BENCHMARKS.md: `lamina simulate` captures of the examples with
# the paper rig (612×512, noise, two held-out lights), then `lamina fit` at 256² against the
# ground truth. Prints the errors and timings `lamina fit` records in material.json.
#   bash scripts/bench-fit.sh [OUT_DIR] [MATERIALS...] [-- extra lamina fit args]
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-/tmp/lamina-bench-fit}"; shift || true
materials=("leaf" "paper")
if [[ $# -gt 0 && "$1" != "--" ]]; then materials=(); while [[ $# -gt 0 && "$1" != "--" ]]; do materials+=("$1"); shift; done; fi
[[ "${1:-}" == "--" ]] && shift
model="${LAMINA_BENCH_MODEL:-basic}"
spp="${LAMINA_BENCH_SPP:-4}"
mkdir -p "$out"
cargo build -q --release -p lamina-native --locked
lamina=target/release/lamina
[[ -n "${CARGO_TARGET_DIR:-}" ]] && lamina="$CARGO_TARGET_DIR/release/lamina"
for m in "${materials[@]}"; do
  b="$out/$m-$model.lamina"; t="$out/$m-$model-truth.laminamat"; f="$out/$m-$model-fit.laminamat"
  echo "== $m ($model model): simulate"
  /usr/bin/time -f "simulate %e s" "$lamina" simulate --material "example:$m" --model "$model" --rig paper \
    --texture-resolution 256 --spp "$spp" --noise 0.01 --holdout f3,b1 --out "$b" --truth "$t"
  echo "== $m ($model model): fit"
  /usr/bin/time -f "fit %e s" "$lamina" fit "$b" --out "$f" --model "$model" --resolution 256 --truth "$t" --restart "$@"
  python3 - "$f" <<'PY'
import json, sys, zipfile
with zipfile.ZipFile(sys.argv[1]) as z:
    fit = json.loads(z.read("material.json"))["fit"]
for p in fit["phases"]:
    extra = {k: v for k, v in p.items() if k not in ("losses",)}
    print(p["phase"], json.dumps(extra))
print("holdout", json.dumps(fit["holdout"]), "mean", fit["holdout_rmse"])
print("truth", json.dumps(fit.get("truth")))
print("total seconds", fit["seconds"])
PY
done
