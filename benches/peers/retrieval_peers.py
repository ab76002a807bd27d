"""Peer timings for the retrieval benchmarks (never part of the test command).

1. faiss-cpu IndexFlatL2, add + search k = 25: 6 000 queries x 6 000 x 256-d (as in
   ../shared/peers/scripts/opencv_faiss_probe.py).
2. A plain NumPy ScanContext of the same algorithm as crates/retrieval/src/scancontext.rs:
   ring keys (row means of the 40 x 120 image), top-50 ring-key candidates by L2 (brute force
   + argpartition), re-ranked by 1 - max over the 120 column shifts of the mean cosine of the
   columns non-empty in both; 2 000 queries against 2 000 map scans. Columns are normalised
   once; per query one batched matmul gives every column-pair cosine, and the shift sums are a
   fancy-indexed gather of the wrapped diagonals.

Usage (2 threads, like the Rust bench on this 2-core machine):
    OMP_NUM_THREADS=2 OPENBLAS_NUM_THREADS=2 MKL_NUM_THREADS=2 python retrieval_peers.py
faiss uses OMP_NUM_THREADS threads (2 when unset).
Prints one JSON object per line: {"name": ..., "seconds": median wall time, "cpu_seconds":
median process CPU time (all threads) of the same calls}.
"""
import json
import os
import statistics
import sys
import time

import numpy as np

RINGS, SECTORS, CANDIDATES, TOP_N = 40, 120, 50, 25


def med(f, n=5, w=1):
    """(median wall seconds, median process CPU seconds) of n calls after w warm-up calls."""
    for _ in range(w):
        f()
    t, c = [], []
    for _ in range(n):
        s, sc = time.perf_counter(), time.process_time()
        f()
        t.append(time.perf_counter() - s)
        c.append(time.process_time() - sc)
    return statistics.median(t), statistics.median(c)


def random_grids(rng, n):
    empty = rng.random((n, 1, SECTORS)) < 0.15
    g = rng.random((n, RINGS, SECTORS), dtype=np.float32) ** 3
    g[np.broadcast_to(empty, g.shape)] = 0.0
    return g


def normalised_columns(g):
    """(n, 40, 120) -> unit columns (n, 120, 40) and non-empty masks (n, 120)."""
    cols = np.transpose(g, (0, 2, 1))
    norms = np.linalg.norm(cols, axis=2)
    mask = norms > 0
    unit = np.where(mask[..., None], cols / np.where(mask, norms, 1.0)[..., None], 0.0).astype(np.float32)
    return unit, mask


# shift_index[s, c] = (c + s) % 120: the map column paired with query column c at shift s
SHIFT_INDEX = (np.arange(SECTORS)[None, :] + np.arange(SECTORS)[:, None]) % SECTORS
COLS = np.arange(SECTORS)[None, :]


def scancontext(map_g, query_g):
    map_keys = map_g.mean(axis=2)
    map_unit, map_mask = normalised_columns(map_g)
    map_key_sq = (map_keys ** 2).sum(axis=1)
    q_unit_all, q_mask_all = normalised_columns(query_g)
    q_keys = query_g.mean(axis=2)
    out = []
    for qi in range(len(query_g)):
        d = map_key_sq - 2.0 * map_keys @ q_keys[qi] + (q_keys[qi] ** 2).sum()
        cand = np.argpartition(d, CANDIDATES)[:CANDIDATES] if len(d) > CANDIDATES else np.arange(len(d))
        cand = cand[np.lexsort((cand, d[cand]))]
        # cos[j, c, c'] = q_c . m_{j, c'}
        cos = np.matmul(map_unit[cand], q_unit_all[qi].T).transpose(0, 2, 1)
        sums = cos[:, COLS, SHIFT_INDEX].sum(axis=2)  # (j, s)
        counts = (q_mask_all[qi][None, None, :] & map_mask[cand][:, SHIFT_INDEX]).sum(axis=2)
        sims = np.where(counts > 0, sums / np.maximum(counts, 1), 0.0)
        dist = 1.0 - sims.max(axis=1)
        order = np.lexsort((cand, dist))
        out.append(cand[order][:TOP_N])
    return out


def main():
    which = sys.argv[1] if len(sys.argv) > 1 else "all"  # all | knn | scancontext
    rng = np.random.default_rng(0)
    results = []
    try:
        if which == "scancontext":
            raise ImportError
        import faiss

        threads = int(os.environ.get("OMP_NUM_THREADS", "2"))
        faiss.omp_set_num_threads(threads)
        nq, nb, d = 6000, 6000, 256
        xb = rng.standard_normal((nb, d)).astype("float32")
        xq = rng.standard_normal((nq, d)).astype("float32")

        def search():
            idx = faiss.IndexFlatL2(d)
            idx.add(xb)
            idx.search(xq, 25)

        wall, cpu = med(search, n=5, w=1)
        results.append({"name": "faiss_flat_l2_6000x6000x256_k25", "seconds": wall, "cpu_seconds": cpu,
                        "version": faiss.__version__, "threads": threads})
    except ImportError:
        if which != "scancontext":
            print("faiss not installed: skipping the kNN peer", file=sys.stderr)
    if which == "knn":
        for r in results:
            print(json.dumps(r))
        return

    map_g, query_g = random_grids(rng, 2000), random_grids(rng, 2000)
    wall, cpu = med(lambda: scancontext(map_g, query_g), n=3, w=1)
    results.append({"name": "numpy_scancontext_2000x2000", "seconds": wall, "cpu_seconds": cpu,
                    "version": np.__version__})
    for r in results:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
