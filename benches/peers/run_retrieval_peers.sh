#!/usr/bin/env bash
# Runs the retrieval criterion benches and their peers (faiss-cpu flat L2, NumPy ScanContext)
# back to back on the same machine and prints the ratios. Peer-only: never part of the tests.
#
#   python3 -m venv /tmp/venv-peers && /tmp/venv-peers/bin/pip install numpy faiss-cpu
#   bash benches/peers/run_retrieval_peers.sh            # PEERS_PYTHON overrides the interpreter
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
py=${PEERS_PYTHON:-/tmp/venv-peers/bin/python}
target=${CARGO_TARGET_DIR:-$root/target}

echo "== peers ($py)"
peers=$(OMP_NUM_THREADS=2 OPENBLAS_NUM_THREADS=2 MKL_NUM_THREADS=2 "$py" "$root/benches/peers/retrieval_peers.py")
echo "$peers"

echo "== cargo bench -p radarloc-retrieval --bench retrieval"
(cd "$root" && cargo bench -p radarloc-retrieval --bench retrieval -- --noplot)

PEERS="$peers" TARGET="$target" "$py" - <<'PY'
import json, os
peers = {p["name"]: p for p in map(json.loads, os.environ["PEERS"].splitlines())}
def rust(name):
    with open(os.path.join(os.environ["TARGET"], "criterion", name, "new", "estimates.json")) as f:
        return json.load(f)["median"]["point_estimate"] / 1e9
knn = rust("knn/6000x6000x256_k25")
sc = rust("scancontext/2000x2000")
print("\n== ratios (same run)")
if "faiss_flat_l2_6000x6000x256_k25" in peers:
    f = peers["faiss_flat_l2_6000x6000x256_k25"]["seconds"]
    print(f"kNN 6000x6000x256 k=25: rust {knn:.3f} s, faiss {f:.3f} s, rust/faiss = {knn / f:.2f} (target <= 0.8)")
n = peers["numpy_scancontext_2000x2000"]["seconds"]
print(f"ScanContext 2000x2000: rust {sc:.3f} s = {2000 / sc:.0f} scans/s, numpy {n:.3f} s = {2000 / n:.0f} scans/s, speed-up {n / sc:.1f}x")
PY
