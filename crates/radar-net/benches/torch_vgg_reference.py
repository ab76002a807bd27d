#!/usr/bin/env python3
"""PyTorch side of the VGG-16/NetVLAD benchmark: a model of the same shape as this crate's
`Vgg16NetVlad` with the synthetic default's configuration (configs/vgg16-netvlad-synthetic.toml:
channels 32, 64, 128, 256, 256; BN + ReLU after each of the 13 cylindrical 3 x 3 convolutions,
circular padding along the width and zero padding along the height; 2 x 2 max pooling after
stages 1-4; NetVLAD with 64 clusters on L2-normalised 256-D local descriptors; linear
projection to 256, L2-normalised), timed like torch_reference.py: median of 7 after 2
warm-ups, process CPU time per run. Training step = train-mode forward + the pair loss of
torch_reference.py + backward (no optimiser), batch 16 of 1 x 64 x 192 images.

    TORCH_THREADS=2 python3 crates/radar-net/benches/torch_vgg_reference.py

Prints `RESULT torch_vgg_<name> median <ms> ms min <ms> ms cpu <ms> ms` lines.
"""
import os
import statistics
import time

import torch
from torch import nn
import torch.nn.functional as F

CHANNELS = (32, 64, 128, 256, 256)
CONVS = (2, 2, 3, 3, 3)
CLUSTERS = 64
OUTPUT_DIM = 256
HEIGHT, WIDTH, BATCH = 64, 192, 16


class CylConv(nn.Module):
    """3 x 3 convolution, circular padding along W, zero padding along H, no bias."""

    def __init__(self, ci, co):
        super().__init__()
        self.conv = nn.Conv2d(ci, co, 3, padding=(1, 0), bias=False)

    def forward(self, x):
        return self.conv(F.pad(x, (1, 1, 0, 0), mode="circular"))


class NetVLAD(nn.Module):
    def __init__(self, clusters, dim):
        super().__init__()
        self.centroids = nn.Parameter(torch.rand(clusters, dim) * 2 - 1)
        self.conv = nn.Conv2d(dim, clusters, 1, bias=True)

    def forward(self, x):
        b, d = x.shape[:2]
        x = F.normalize(x, p=2, dim=1)
        a = F.softmax(self.conv(x).view(b, -1, x.shape[2] * x.shape[3]), dim=1)  # (B, K, N)
        xf = x.view(b, d, -1)  # (B, D, N)
        agg = torch.bmm(a, xf.transpose(1, 2))  # (B, K, D)
        vlad = agg - a.sum(2, keepdim=True) * self.centroids.unsqueeze(0)
        vlad = F.normalize(vlad, p=2, dim=2)
        return F.normalize(vlad.reshape(b, -1), p=2, dim=1)


class Vgg16NetVlad(nn.Module):
    def __init__(self):
        super().__init__()
        layers, ci = [], 1
        for s, (co, n) in enumerate(zip(CHANNELS, CONVS)):
            for _ in range(n):
                layers += [CylConv(ci, co), nn.BatchNorm2d(co), nn.ReLU(inplace=True)]
                ci = co
            if s < 4:
                layers.append(nn.MaxPool2d(2))
        self.trunk = nn.Sequential(*layers)
        self.netvlad = NetVLAD(CLUSTERS, CHANNELS[-1])
        self.projection = nn.Linear(CLUSTERS * CHANNELS[-1], OUTPUT_DIM)

    def forward(self, x):
        return F.normalize(self.projection(self.netvlad(self.trunk(x))), p=2, dim=1)


def pair_loss(d):
    """The loss of torch_reference.py (make_parity.pair_loss): sum of the pair distances
    (0, 1), (2, 3), ... minus the distance (0, 2)."""
    dist = lambda i, j: ((d[i] - d[j]) ** 2).sum().sqrt()  # noqa: E731
    loss = dist(0, 1)
    for k in range(1, d.shape[0] // 2):
        loss = loss + dist(2 * k, 2 * k + 1)
    return loss - dist(0, 2)


def timed(name, fn, warmup=2, runs=7):
    for _ in range(warmup):
        fn()
    ts, cs = [], []
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
        cs.append((time.process_time() - c) * 1e3)
    print(f"RESULT torch_vgg_{name} median {statistics.median(ts):.1f} ms min {min(ts):.1f} ms "
          f"cpu {statistics.median(cs):.1f} ms threads {torch.get_num_threads()}", flush=True)


def main():
    torch.set_num_threads(int(os.environ.get("TORCH_THREADS", "2")))
    torch.manual_seed(0)
    print(f"INFO torch {torch.__version__} threads={torch.get_num_threads()} "
          f"cpu_capability={torch.backends.cpu.get_cpu_capability()} "
          f"loadavg={open('/proc/loadavg').read().split()[0]}", flush=True)
    model = Vgg16NetVlad()
    x = torch.randn(BATCH, 1, HEIGHT, WIDTH, generator=torch.Generator().manual_seed(1))
    model.eval()

    def fwd():
        with torch.no_grad():
            model(x)
    timed(f"eval_b{BATCH}", fwd)
    model.train()

    def step():
        model.zero_grad(set_to_none=True)
        pair_loss(model(x)).backward()
    timed(f"train_b{BATCH}", step)


if __name__ == "__main__":
    main()
