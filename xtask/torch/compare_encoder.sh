#!/usr/bin/env bash
# The encoder benchmark against PyTorch in one sitting (`docs/benchmarks.md`,
# Networks): our `encoder_forward_backward_host` and `xtask/torch/encoder_bench.py`
# alternately, ROUNDS times, with the same allocator settings and 2 threads.
# Not part of CI. Makes a scratch virtual environment with a torch CPU wheel
# from the package registry on first use (`xtask/torch/common.sh`).
#
#   xtask/torch/compare_encoder.sh [ROUNDS]        (default 2)
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds="${1:-2}"
source xtask/torch/common.sh
bench=$(bench_binary dhm-model networks)
grep -m1 "model name" /proc/cpuinfo || true
for round in $(seq "$rounds"); do
    echo "## round $round: project (host kernels)"
    "$bench" --bench encoder_forward_backward_host
    echo "## round $round: PyTorch"
    "$venv/bin/python" xtask/torch/encoder_bench.py 2
done
