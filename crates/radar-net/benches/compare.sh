#!/bin/sh
# Interleaved RadarLoc timings, PyTorch vs this crate, same machine, same minutes.
#   sh crates/radar-net/benches/compare.sh [rounds] [threads]
# Needs /tmp/venv-torch (python3 -m venv /tmp/venv-torch && /tmp/venv-torch/bin/pip install torch safetensors)
# and `cargo build --release -p radarloc-radar-net --example train_step`.
set -e
ROUNDS=${1:-2}
THREADS=${2:-2}
BIN=target/release/examples/train_step
PY=${PYTHON:-/tmp/venv-torch/bin/python}
for r in $(seq "$ROUNDS"); do
  echo "round $r, loadavg $(cut -d' ' -f1 /proc/loadavg)"
  TORCH_THREADS=$THREADS "$PY" crates/radar-net/benches/torch_reference.py | grep RESULT
  export RAYON_NUM_THREADS=$THREADS CANDLE_NUM_THREADS=$THREADS
  $BIN eval 9 1 | grep -E "RESULT|RSS"
  $BIN eval 9 16 | grep -E "RESULT|RSS"
  $BIN train 9 16 | grep -E "RESULT|RSS"
done
