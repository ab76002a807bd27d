#!/usr/bin/env bash
# A/B of two built kNN bench binaries against faiss in the same rounds (peer-only, never a
# test): per round faiss IndexFlatL2, then binary A, then binary B; prints both ratios.
#
#   bash benches/peers/ab_knn.sh OLD_BENCH_BIN NEW_BENCH_BIN [ROUNDS]
#   (bench binaries: target/release/deps/retrieval-<hash>, built by
#    `cargo bench -p radarloc-retrieval --bench retrieval --no-run` at the two commits)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
py=${PEERS_PYTHON:-/tmp/venv-peers/bin/python}
a=$1; b=$2; rounds=${3:-4}
export OMP_NUM_THREADS=2 OPENBLAS_NUM_THREADS=2 MKL_NUM_THREADS=2
cd "$root"
med() { "$py" -c 'import json,sys; print(json.load(open(sys.argv[1]))["median"]["point_estimate"]/1e9)' target/criterion/knn/6000x6000x256_k25/new/estimates.json; }
for r in $(seq "$rounds"); do
  f=$("$py" benches/peers/retrieval_peers.py knn | "$py" -c 'import json,sys; print(json.loads(sys.stdin.readline())["seconds"])')
  "$a" --bench --noplot knn/ >/dev/null 2>&1; o=$(med)
  "$b" --bench --noplot knn/ >/dev/null 2>&1; n=$(med)
  "$py" -c "print(f'round $r: faiss {$f:.3f} s, A {$o:.3f} s, B {$n:.3f} s, A/faiss {$o/$f:.2f}, B/faiss {$n/$f:.2f}')"
done
