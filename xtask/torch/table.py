"""The table of `xtask/torch/compare_training.sh`: reads its logs (divan tables
of our benches, the PyTorch scripts' lines) and prints, per workload, the
medians of every round and the ratio ours / PyTorch (below 1: ours is
faster). Standard library only.

    python3 xtask/torch/table.py LOGDIR ROUNDS
"""

import os
import re
import sys

UNITS = {"ns": 1e-6, "µs": 1e-3, "us": 1e-3, "ms": 1.0, "s": 1e3}
TIME = r"([\d.]+) (ns|µs|us|ms|s)\b"
DIVAN_ROW = re.compile(r"[├╰]─ (\S+)\s+" + TIME + r"\s+│\s+" + TIME + r"\s+│\s+" + TIME)
DIVAN_GROUP = re.compile(r"[├╰]─ (\S+)\s+│")


def ms(value, unit):
    return float(value) * UNITS[unit]


def divan_medians(path):
    """{'group/name': median ms} of one divan table."""
    out, group = {}, None
    with open(path, encoding="utf-8") as f:
        for line in f:
            row = DIVAN_ROW.search(line)
            if row:
                name = row.group(1)
                nested = row.start() > 0
                key = f"{group}/{name}" if nested and group else name
                out[key] = ms(row.group(6), row.group(7))
                continue
            g = DIVAN_GROUP.search(line)
            if g:
                group = g.group(1)
    return out


def torch_medians(path):
    """{'name': median ms} of the PyTorch scripts' `NAME: median X ms` lines."""
    out = {}
    with open(path, encoding="utf-8") as f:
        for line in f:
            m = re.match(r"(.+?): median ([\d.]+) ms", line)
            if m:
                out[m.group(1)] = float(m.group(2))
    return out


def span(values, digits=1):
    lo, hi = min(values), max(values)
    f = f"{{:.{digits}f}}"
    return f.format(lo) if f.format(lo) == f.format(hi) else f"{f.format(lo)}-{f.format(hi)}"


def main():
    logs, rounds = sys.argv[1], int(sys.argv[2])
    rows = []
    per_round = []
    for r in range(1, rounds + 1):
        base = os.path.join(logs, f"round{r}")
        ours = {}
        for part in ("decoder", "step", "inference", "depth", "encoder"):
            ours.update(divan_medians(f"{base}-ours-{part}.txt"))
        torch = torch_medians(f"{base}-torch-decoder.txt")
        torch.update(torch_medians(f"{base}-torch-encoder.txt"))
        per_round.append((ours, torch))

    def row(label, ours_of, torch_of, digits=1):
        o = [ours_of(a) for a, _ in per_round]
        t = [torch_of(a, b) for a, b in per_round]
        ratio = [x / y for x, y in zip(o, t)]
        rows.append((label, span(t, digits), span(o, digits), span(ratio, 2)))

    enc = "encoder_forward_backward_host"
    row(
        "encoder fwd+bwd, ResNet-18 w16, 128 px, B = 8 (ms)",
        lambda o: o[f"{enc}/R18/w16/128px/B8"],
        lambda o, t: t["R18/w16/128px/B8 channels_last"],
    )
    row(
        "encoder fwd+bwd, ResNet-50, 256 px, B = 4 (ms)",
        lambda o: o[f"{enc}/R50/w64/256px/B4"],
        lambda o, t: t["R50/w64/256px/B4 channels_last"],
        0,
    )
    for b in (8, 32):
        row(
            f"decoder path, B = {b} (ms)",
            lambda o, b=b: o[f"decoder_path/{b}"],
            lambda o, t, b=b: t[f"decoder_path B={b}"],
        )
    row(
        "whole default-preset step, B = 8 (ms; PyTorch: its encoder + its decoder path + our depth loss)",
        lambda o: o["default_preset_step"],
        lambda o, t: t["R18/w16/128px/B8 channels_last"] + t["decoder_path B=8"] + o["depth_loss"],
    )
    for b in (1, 32):
        row(
            f"inference, decoder + FK + LBS, B = {b} (ms)",
            lambda o, b=b: o[f"decode_inference_host/{b}"],
            lambda o, t, b=b: t[f"decode_inference B={b}"],
            2,
        )
    print(f"\n{rounds} round(s), medians; ratio = ours / PyTorch\n")
    print("| workload | PyTorch | ours | ours / PyTorch |")
    print("|---|---:|---:|---:|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
