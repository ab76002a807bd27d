#!/usr/bin/env python3
"""PyTorch side of the radar-net benchmarks: the published RadarLoc model of the peer
script ../shared/peers/scripts/make_parity.py (its RadarLoc, init_weights and pair_loss),
timed like its `time_model` (median of 7 after 2 warm-ups; batch-16 input = the 4 fixture
images tiled 4x), plus process CPU time per run and peak RSS of the training step.

    TORCH_THREADS=2 /tmp/venv-torch/bin/python crates/radar-net/benches/torch_reference.py

Prints `RESULT <name> median <ms> min <ms> cpu <ms>` lines.
"""
import copy
import os
import resource
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SHARED = os.path.abspath(os.path.join(HERE, "..", "..", "..", "..", "shared"))
sys.path.insert(0, os.path.join(SHARED, "peers", "scripts"))

import torch  # noqa: E402
import make_parity as mp  # noqa: E402


def timed(name, fn, warmup=2, runs=7):
    for _ in range(warmup):
        fn()
    ts, cs = [], []
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
        cs.append((time.process_time() - c) * 1e3)
    print(f"RESULT torch_{name} median {statistics.median(ts):.1f} ms min {min(ts):.1f} ms "
          f"cpu {statistics.median(cs):.1f} ms threads {torch.get_num_threads()}", flush=True)


def main():
    torch.set_num_threads(int(os.environ.get("TORCH_THREADS", "2")))
    print(f"INFO torch {torch.__version__} threads={torch.get_num_threads()} "
          f"cpu_capability={torch.backends.cpu.get_cpu_capability()} "
          f"loadavg={open('/proc/loadavg').read().split()[0]}", flush=True)
    model = mp.RadarLoc()
    mp.init_weights(model)
    fixture = os.path.join(SHARED, "fixtures", "torch", "inputs.safetensors")
    if os.path.exists(fixture):
        from safetensors.torch import load_file
        x4 = load_file(fixture)["x"]
    else:
        x4 = torch.randn(4, 1, 128, 384, generator=torch.Generator().manual_seed(1))
    m = copy.deepcopy(model).eval()
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    for b in (1, 16):
        xb = x4.repeat(4, 1, 1, 1)[:b].contiguous()

        def fwd():
            with torch.no_grad():
                m(xb)
        timed(f"eval_b{b}", fwd)
    mt = copy.deepcopy(model).train()
    x16 = x4.repeat(4, 1, 1, 1).contiguous()

    def step():
        mt.zero_grad(set_to_none=True)
        mp.pair_loss(mt(x16)).backward()
    timed("train_b16", step)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"RESULT torch_peak_rss_mib {peak:.0f} (after import + model: {base:.0f})", flush=True)


if __name__ == "__main__":
    main()
