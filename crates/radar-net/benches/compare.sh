#!/bin/sh
# Interleaved timings, PyTorch vs this crate, same machine, same minutes: RadarLoc (eval
# batch 1 and 16, training step batch 16) and the VGG-16/NetVLAD baseline in the synthetic
# default's shape (eval and training step, batch 16); prints the CPU model, the load average
# and each round's ratios ours / PyTorch (wall median and CPU-time median). RadarLoc's eval
# at batch 16 is also run with the opt-in bf16 inference (`eval_b16_bf16`, against
# PyTorch's f32; on CPUs without AVX512_BF16 it is the f32 path).
#   sh crates/radar-net/benches/compare.sh [rounds] [threads] [radarloc|vgg|all]
# Needs a venv with torch and safetensors (PYTHON=/path/to/venv/bin/python, default
# /tmp/venv-torch/bin/python: python3 -m venv /tmp/venv-torch && /tmp/venv-torch/bin/pip install torch safetensors)
# and `cargo build --release -p radarloc-radar-net --example train_step` (BIN= another binary).
set -e
ROUNDS=${1:-2}
THREADS=${2:-2}
WHAT=${3:-all}
BIN=${BIN:-${CARGO_TARGET_DIR:-target}/release/examples/train_step}
PY=${PYTHON:-/tmp/venv-torch/bin/python}
OUT=$(mktemp)
trap 'rm -f "$OUT"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), threads $THREADS"
for r in $(seq "$ROUNDS"); do
  echo "round $r, loadavg $(cut -d' ' -f1-3 /proc/loadavg)"
  : > "$OUT"
  export RAYON_NUM_THREADS=$THREADS CANDLE_NUM_THREADS=$THREADS
  if [ "$WHAT" != vgg ]; then
    TORCH_THREADS=$THREADS "$PY" crates/radar-net/benches/torch_reference.py | grep RESULT | tee -a "$OUT"
    for args in "eval 9 1" "eval 9 16" "train 9 16" "eval 9 16 custom bf16"; do
      # shellcheck disable=SC2086
      "$BIN" $args | grep -E "RESULT|RSS" | tee -a "$OUT"
    done
  fi
  if [ "$WHAT" != radarloc ]; then
    TORCH_THREADS=$THREADS "$PY" crates/radar-net/benches/torch_vgg_reference.py | grep RESULT | tee -a "$OUT"
    for args in "vgg-eval 6 16" "vgg-train 6 16"; do
      # shellcheck disable=SC2086
      "$BIN" $args | grep -E "RESULT|RSS" | tee -a "$OUT"
    done
  fi
  # RESULT <name> median <ms> ms min <ms> ms cpu <ms> ms ...
  awk -v load="$(cut -d' ' -f1 /proc/loadavg)" '
    $1 == "RESULT" && $2 ~ /^torch_/ { k = substr($2, 7); tw[k] = $4; tc[k] = $10 }
    $1 == "RESULT" && $2 ~ /_Custom$/ { k = $2; sub(/_Custom$/, "", k); ow[k] = $4; oc[k] = $10 }
    $1 == "RESULT" && $2 ~ /_Custom_bf16$/ { k = $2; sub(/_Custom_bf16$/, "", k); bw[k] = $4; bc[k] = $10 }
    END {
      n = split("eval_b1 eval_b16 train_b16 vgg_eval_b16 vgg_train_b16", ks, " ")
      for (i = 1; i <= n; i++) {
        k = ks[i]
        if ((k in tw) && (k in ow) && tw[k] > 0 && tc[k] > 0)
          printf "RATIO %s ours/pytorch wall %.2f (%.1f / %.1f ms) cpu %.2f (%.1f / %.1f ms) load %s\n", k, ow[k] / tw[k], ow[k], tw[k], oc[k] / tc[k], oc[k], tc[k], load
        if ((k in tw) && (k in bw) && tw[k] > 0 && tc[k] > 0)
          printf "RATIO %s_bf16 ours(bf16 inference)/pytorch(f32) wall %.2f (%.1f / %.1f ms) cpu %.2f (%.1f / %.1f ms) load %s\n", k, bw[k] / tw[k], bw[k], tw[k], bc[k] / tc[k], bc[k], tc[k], load
      }
    }' "$OUT"
done
