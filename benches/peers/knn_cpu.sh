#!/usr/bin/env bash
# kNN process CPU time, Rust vs faiss-cpu, at THREADS threads (default 1), interleaved
# rounds (peer-only, never a test). On a loaded machine CPU time at one thread is the
# ratio least affected by the other load (wall time there measures the scheduler too).
# Per round: faiss IndexFlatL2 add + search (median CPU of 5 calls), then each given
# `knn_profile` example binary (median CPU of its rounds, index build + search).
#
#   cargo build --release -p radarloc-retrieval --example knn_profile
#   bash benches/peers/knn_cpu.sh [ROUNDS [PROFILE_BIN...]]   # default: target/release/examples/knn_profile
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
py=${PEERS_PYTHON:-/tmp/venv-peers/bin/python}
rounds=${1:-3}; shift || true
[ $# -gt 0 ] || set -- "$root/target/release/examples/knn_profile"
threads=${THREADS:-1}
export OMP_NUM_THREADS=$threads OPENBLAS_NUM_THREADS=$threads MKL_NUM_THREADS=$threads
export RAYON_NUM_THREADS=$threads
echo "threads $threads, load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
cd "$root"
all=""
for r in $(seq "$rounds"); do
  f=$("$py" benches/peers/retrieval_peers.py knn | "$py" -c 'import json,sys; print(json.loads(sys.stdin.readline())["cpu_seconds"])')
  line="round $r (load $(cut -d' ' -f1 /proc/loadavg)): faiss cpu $(printf %.3f "$f") s"
  for b in "$@"; do
    c=$("$b" 5 | "$py" -c 'import re,statistics,sys; print(statistics.median(float(re.search(r"([0-9.]+) s cpu", l).group(1)) for l in sys.stdin))')
    line="$line | $(basename "$b") cpu $(printf %.3f "$c") s ($("$py" -c "print(f'{$c / $f:.2f}')"))"
    all="$all $(basename "$b"):$c/$f"
  done
  echo "$line"
done
"$py" - "$all" <<'PY'
import statistics, sys
by = {}
for item in sys.argv[1].split():
    name, ratio = item.split(":")
    c, f = map(float, ratio.split("/"))
    by.setdefault(name, []).append(c / f)
for name, ratios in by.items():
    print(f"{name}: rust/faiss CPU per round {', '.join(f'{r:.2f}' for r in ratios)}; median {statistics.median(ratios):.2f} (target <= 0.8)")
PY
