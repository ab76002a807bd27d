#!/bin/sh
# Interleaved RadarLoc timings, PyTorch vs this crate, same machine, same minutes; prints
# each round's ratios ours / PyTorch (wall median and CPU-time median).
#   sh crates/radar-net/benches/compare.sh [rounds] [threads]
# Needs /tmp/venv-torch (python3 -m venv /tmp/venv-torch && /tmp/venv-torch/bin/pip install torch safetensors)
# and `cargo build --release -p radarloc-radar-net --example train_step`.
set -e
ROUNDS=${1:-2}
THREADS=${2:-2}
BIN=target/release/examples/train_step
PY=${PYTHON:-/tmp/venv-torch/bin/python}
OUT=$(mktemp)
trap 'rm -f "$OUT"' EXIT
for r in $(seq "$ROUNDS"); do
  echo "round $r, loadavg $(cut -d' ' -f1 /proc/loadavg)"
  TORCH_THREADS=$THREADS "$PY" crates/radar-net/benches/torch_reference.py | grep RESULT | tee "$OUT"
  export RAYON_NUM_THREADS=$THREADS CANDLE_NUM_THREADS=$THREADS
  for args in "eval 9 1" "eval 9 16" "train 9 16"; do
    # shellcheck disable=SC2086
    $BIN $args | grep -E "RESULT|RSS" | tee -a "$OUT"
  done
  # RESULT <name> median <ms> ms min <ms> ms cpu <ms> ms ...
  awk '
    $1 == "RESULT" && $2 ~ /^torch_(eval|train)/ { k = substr($2, 7); tw[k] = $4; tc[k] = $10 }
    $1 == "RESULT" && $2 ~ /_Custom$/ { k = $2; sub(/_Custom$/, "", k); ow[k] = $4; oc[k] = $10 }
    END {
      n = split("eval_b1 eval_b16 train_b16", ks, " ")
      for (i = 1; i <= n; i++) {
        k = ks[i]
        if ((k in tw) && (k in ow) && tw[k] > 0 && tc[k] > 0)
          printf "RATIO %s ours/pytorch wall %.2f (%.1f / %.1f ms) cpu %.2f (%.1f / %.1f ms)\n", k, ow[k] / tw[k], ow[k], tw[k], oc[k] / tc[k], oc[k], tc[k]
      }
    }' "$OUT"
done
