"""PyTorch side of the encoder benchmark (`docs/benchmarks.md`, Networks).

The same networks as `dhm-model`'s `networks` bench: a ResNet (basic blocks
for ResNet-18, bottlenecks with expansion 4 for ResNet-50, stage widths
`base * 2^k`, stem 7x7 stride 2 + 3x3 max pool), global average pool, two
512-wide FC layers and `pi * tanh` to the 28 pose values. Timed: forward +
backward of `sum(theta * u)`, every parameter gradient (the images need
none, as in training), medians over the repetitions. Not part of CI; run in a scratch
virtual environment with a torch CPU wheel:

    OMP_NUM_THREADS=2 OMP_WAIT_POLICY=ACTIVE python xtask/torch/encoder_bench.py

Prints one line per workload and memory format.
"""

import math
import statistics
import sys
import time

import torch
from torch import nn


def conv_bn(c_in, c_out, k, stride, relu):
    layers = [
        nn.Conv2d(c_in, c_out, k, stride=stride, padding=k // 2, bias=False),
        nn.BatchNorm2d(c_out),
    ]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class Basic(nn.Module):
    expansion = 1

    def __init__(self, c_in, planes, stride):
        super().__init__()
        self.a = conv_bn(c_in, planes, 3, stride, True)
        self.b = conv_bn(planes, planes, 3, 1, False)
        self.down = (
            conv_bn(c_in, planes, 1, stride, False)
            if stride != 1 or c_in != planes
            else None
        )

    def forward(self, x):
        skip = x if self.down is None else self.down(x)
        return torch.relu(self.b(self.a(x)) + skip)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, c_in, planes, stride):
        super().__init__()
        out = planes * 4
        self.a = conv_bn(c_in, planes, 1, 1, True)
        self.b = conv_bn(planes, planes, 3, stride, True)
        self.c = conv_bn(planes, out, 1, 1, False)
        self.down = (
            conv_bn(c_in, out, 1, stride, False) if stride != 1 or c_in != out else None
        )

    def forward(self, x):
        skip = x if self.down is None else self.down(x)
        return torch.relu(self.c(self.b(self.a(x))) + skip)


class Encoder(nn.Module):
    def __init__(self, depth, base):
        super().__init__()
        block, counts = (Basic, [2, 2, 2, 2]) if depth == 18 else (Bottleneck, [3, 4, 6, 3])
        self.stem = conv_bn(3, base, 7, 2, True)
        self.pool = nn.MaxPool2d(3, 2, 1)
        blocks, c_in = [], base
        for stage, n in enumerate(counts):
            planes = base * 2**stage
            for i in range(n):
                stride = 2 if (i == 0 and stage > 0) else 1
                blocks.append(block(c_in, planes, stride))
                c_in = planes * block.expansion
        self.blocks = nn.Sequential(*blocks)
        self.head = nn.Sequential(
            nn.Linear(c_in, 512), nn.ReLU(), nn.Linear(512, 512), nn.ReLU(), nn.Linear(512, 28)
        )

    def forward(self, x):
        f = self.blocks(self.pool(self.stem(x))).mean((2, 3))
        return math.pi * torch.tanh(self.head(f))


def bench(depth, base, side, batch, channels_last, reps):
    torch.manual_seed(0)
    model = Encoder(depth, base).train()
    x = torch.rand(batch, 3, side, side)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    u = torch.randn(batch, 28)
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        model.zero_grad(set_to_none=True)
        (model(x) * u).sum().backward()
        _ = model.stem[0].weight.grad.sum().item()
        times.append(time.perf_counter() - t)
    warm = times[2:] if len(times) > 4 else times
    return statistics.median(warm), min(warm)


def main():
    torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for name, depth, base, side, batch, reps in [
        ("R18/w16/128px/B8", 18, 16, 128, 8, 30),
        ("R18/w16/128px/B16", 18, 16, 128, 16, 20),
        ("R50/w64/256px/B4", 50, 64, 256, 4, 8),
    ]:
        for cl in (True, False):
            med, fast = bench(depth, base, side, batch, cl, reps)
            fmt = "channels_last" if cl else "NCHW"
            print(f"{name} {fmt}: median {med * 1e3:.1f} ms (fastest {fast * 1e3:.1f})")


if __name__ == "__main__":
    main()
