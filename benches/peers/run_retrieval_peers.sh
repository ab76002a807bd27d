#!/usr/bin/env bash
# Runs the retrieval criterion benches and their peers (faiss-cpu flat L2, NumPy ScanContext)
# on the same machine and prints the ratios. The machine is shared and its load drifts, so
# each pair is measured ROUNDS times back to back (peer, then Rust) and the median of the
# per-round ratios is reported. Peer-only: never part of the tests.
#
#   python3 -m venv /tmp/venv-peers && /tmp/venv-peers/bin/pip install numpy faiss-cpu
#   bash benches/peers/run_retrieval_peers.sh      # PEERS_PYTHON, ROUNDS (default 3) override
#   BENCH_BIN=target/release/deps/retrieval-<hash> bash ...   # run an already built bench
#                                                  # binary (no cargo, no target-dir lock)
#   THREADS=1 ONLY=knn bash ...    # both sides at THREADS threads (default 2: OMP for faiss,
#                                  # RAYON_NUM_THREADS for Rust); ONLY=knn|scancontext
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
py=${PEERS_PYTHON:-/tmp/venv-peers/bin/python}
target=${CARGO_TARGET_DIR:-$root/target}
rounds=${ROUNDS:-3}
threads=${THREADS:-2}
only=${ONLY:-all}
export OMP_NUM_THREADS=$threads OPENBLAS_NUM_THREADS=$threads MKL_NUM_THREADS=$threads
export RAYON_NUM_THREADS=$threads
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'); threads $threads, load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"

bench() {
  if [ -n "${BENCH_BIN:-}" ]; then (cd "$root" && "$BENCH_BIN" --bench --noplot "$1" >/dev/null)
  else (cd "$root" && cargo bench -q -p radarloc-retrieval --bench retrieval -- --noplot "$1" >/dev/null); fi
}
[ -n "${BENCH_BIN:-}" ] || (cd "$root" && cargo bench -p radarloc-retrieval --bench retrieval --no-run)
median_s() { "$py" -c 'import json,sys; print(json.load(open(sys.argv[1]))["median"]["point_estimate"]/1e9)' "$1"; }
peer_s() { "$py" "$root/benches/peers/retrieval_peers.py" "$1" | "$py" -c 'import json,sys; print(json.loads(sys.stdin.readline())["seconds"])'; }

knn_pairs=""; knn32_pairs=""; sc_pairs=""
for round in $(seq "$rounds"); do
  if [ "$only" != scancontext ]; then
    f=$(peer_s knn)
    bench knn/
    r=$(median_s "$target/criterion/knn/6000x6000x256_k25/new/estimates.json")
    r32=$(median_s "$target/criterion/knn/6000x6000x256_k25_f32/new/estimates.json")
    echo "round $round kNN 6000x6000x256 k=25: faiss $f s, rust $r s (auto kernel), $r32 s (f32 AVX-512 kernel) (load $(cut -d' ' -f1 /proc/loadavg))"
    knn_pairs="$knn_pairs $f:$r"; knn32_pairs="$knn32_pairs $f:$r32"
  fi
  if [ "$only" != knn ]; then
    n=$(peer_s scancontext)
    bench scancontext/
    s=$(median_s "$target/criterion/scancontext/2000x2000/new/estimates.json")
    echo "round $round ScanContext 2000x2000: numpy $n s, rust $s s"
    sc_pairs="$sc_pairs $n:$s"
  fi
done

"$py" - "$knn_pairs" "$sc_pairs" "$threads" "$knn32_pairs" <<'PY'
import statistics, sys
knn = [tuple(map(float, p.split(":"))) for p in sys.argv[1].split()]
sc = [tuple(map(float, p.split(":"))) for p in sys.argv[2].split()]
knn32 = [tuple(map(float, p.split(":"))) for p in sys.argv[4].split()]
if knn:
    r = statistics.median(rust / faiss for faiss, rust in knn)
    print(f"\nkNN ({sys.argv[3]} threads) rust/faiss per round: {', '.join(f'{b / a:.2f}' for a, b in knn)}; median {r:.2f} (target <= 0.8)")
if knn32:
    r = statistics.median(rust / faiss for faiss, rust in knn32)
    print(f"kNN, f32 AVX-512 kernel forced, rust/faiss per round: {', '.join(f'{b / a:.2f}' for a, b in knn32)}; median {r:.2f}")
if sc:
    s = statistics.median(numpy / rust for numpy, rust in sc)
    rs = statistics.median(2000 / rust for _, rust in sc)
    ns = statistics.median(2000 / numpy for numpy, _ in sc)
    print(f"ScanContext: rust {rs:.0f} scans/s, numpy {ns:.0f} scans/s (medians); speed-up per round median {s:.1f}x")
PY
