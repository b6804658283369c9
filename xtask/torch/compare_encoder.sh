#!/usr/bin/env bash
# The encoder benchmark against PyTorch in one sitting (`docs/benchmarks.md`,
# Networks): our `encoder_forward_backward_host` and `xtask/torch/encoder_bench.py`
# alternately, ROUNDS times, with the same allocator settings and 2 threads.
# Not part of CI. Makes a scratch virtual environment with a torch CPU wheel
# from the package registry on first use.
#
#   xtask/torch/compare_encoder.sh [ROUNDS]        (default 2)
#
# DHM_TORCH_VENV picks the environment's folder (default target/torch-venv).
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds="${1:-2}"
venv="${DHM_TORCH_VENV:-target/torch-venv}"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet torch
fi
export MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=2147483647 \
    MALLOC_TOP_PAD_=268435456 OMP_NUM_THREADS=2 OMP_WAIT_POLICY=ACTIVE
bench=$(cargo bench --profile dev -p dhm-model --bench networks --no-run 2>&1 |
    sed -n 's/.*Executable benches\/networks.rs (\(.*\))/\1/p')
[ -n "$bench" ] || { echo "compare_encoder: could not build the networks bench" >&2; exit 1; }
grep -m1 "model name" /proc/cpuinfo || true
for round in $(seq "$rounds"); do
    echo "## round $round: project (host kernels)"
    "$bench" --bench encoder_forward_backward_host
    echo "## round $round: PyTorch"
    "$venv/bin/python" xtask/torch/encoder_bench.py 2
done
