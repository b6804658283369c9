#!/usr/bin/env bash
# The training and inference workloads against PyTorch in one sitting
# (`docs/benchmarks.md`, "Against PyTorch"): the encoder, the decoder path
# at B = 8 and 32, the whole default-preset step and decoder inference, ours
# and PyTorch's alternately, ROUNDS times, then one table of medians and
# ratios (`xtask/torch/table.py`). Not part of CI. Makes a scratch virtual
# environment with a torch CPU wheel on first use (`xtask/torch/common.sh`).
#
#   xtask/torch/compare_training.sh [ROUNDS]       (default 2)
#
# The logs stay in target/torch-compare/.
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds="${1:-2}"
source xtask/torch/common.sh
networks=$(bench_binary dhm-model networks)
train_step=$(bench_binary dhm-train train_step)
texture=$(bench_binary dhm-train texture_loss)
logs=target/torch-compare
rm -rf "$logs"
mkdir -p "$logs"
grep -m1 "model name" /proc/cpuinfo | tee "$logs/cpu.txt" || true
for round in $(seq "$rounds"); do
    echo "round $round of $rounds" >&2
    out="$logs/round$round"
    # Ours: the step-0 loss terms go to stderr, the tables to stdout.
    "$train_step" --bench decoder_path --skip tensor_lbs >"$out-ours-decoder.txt" 2>"$out-ours-terms.txt"
    "$train_step" --bench --exact train_step::default_preset_step >"$out-ours-step.txt" 2>/dev/null
    "$train_step" --bench decode_inference_host >"$out-ours-inference.txt" 2>/dev/null
    "$texture" --bench --exact texture_loss::depth_loss >"$out-ours-depth.txt" 2>/dev/null
    "$networks" --bench encoder_forward_backward_host >"$out-ours-encoder.txt" 2>/dev/null
    "$venv/bin/python" xtask/torch/decoder_bench.py 20 >"$out-torch-decoder.txt" 2>/dev/null
    "$venv/bin/python" xtask/torch/encoder_bench.py 2 >"$out-torch-encoder.txt" 2>/dev/null
done
python3 xtask/torch/table.py "$logs" "$rounds"
