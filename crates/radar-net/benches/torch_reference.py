#!/usr/bin/env python3
"""PyTorch side of the radar-net benchmarks: the published RadarLoc model of the peer
script ../shared/peers/scripts/make_parity.py, timed with its own `time_model`
(torch.set_num_threads(2), median of 7 after 2 warm-ups, batch-16 input = the 4 fixture
images tiled 4x), plus peak RSS of the training step.

    /tmp/venv-torch/bin/python crates/radar-net/benches/torch_reference.py

Prints `RESULT <name> <median ms> <min ms>` lines.
"""
import copy
import os
import resource
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
SHARED = os.path.abspath(os.path.join(HERE, "..", "..", "..", "..", "shared"))
sys.path.insert(0, os.path.join(SHARED, "peers", "scripts"))

import torch  # noqa: E402
import make_parity as mp  # noqa: E402


def rss_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main():
    torch.set_num_threads(2)
    print(f"INFO torch {torch.__version__} threads={torch.get_num_threads()} "
          f"cpu_capability={torch.backends.cpu.get_cpu_capability()}", flush=True)
    model = mp.RadarLoc()
    mp.init_weights(model)
    fixture = os.path.join(SHARED, "fixtures", "torch", "inputs.safetensors")
    if os.path.exists(fixture):
        from safetensors.torch import load_file
        x4 = load_file(fixture)["x"]
    else:
        x4 = torch.randn(4, 1, 128, 384, generator=torch.Generator().manual_seed(1))
    res = mp.time_model(model, x4)
    for key in ("eval_forward_b1", "eval_forward_b16", "train_step_b16"):
        runs = res[key + "_runs_s"]
        print(f"RESULT {key} {res[key + '_s'] * 1e3:.2f} {min(runs) * 1e3:.2f}", flush=True)
    print(f"INFO loadavg {res['loadavg_1min_before']} -> {res['loadavg_1min_after']}")
    # peak RSS of training steps, above the import/model baseline
    base = rss_mib()
    mt = copy.deepcopy(model).train()
    x16 = x4.repeat(4, 1, 1, 1).contiguous()
    for _ in range(3):
        mt.zero_grad(set_to_none=True)
        mp.pair_loss(mt(x16)).backward()
    print(f"RESULT peak_rss_train_step_b16_mib {rss_mib():.0f} (baseline before the steps {base:.0f})")


if __name__ == "__main__":
    main()
