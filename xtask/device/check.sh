#!/usr/bin/env bash
# The real-GPU check of the wgpu backend, for a machine with a GPU but no
# network and no Rust toolchain. Build the kit first, where cargo works:
#   cargo xtask device-kit            # writes .device-kit/ (dhm.xz, loader .debs)
# then, on the GPU machine, from the repository root, with .device-kit carried:
#   bash xtask/device/check.sh
#
# Stages (each under its own time limit; a stage that does not fit in what
# is left of CHECK_BUDGET_S is skipped and says so):
#   1. the default synthetic capture (dhm synth), unless DATA names one;
#   2. the default preset on wgpu, 30 steps: per-phase step times;
#   3. the rest of that run (--resume, the whole 840-step default training)
#      and dhm eval on the test gestures: the first whole training on a GPU;
#   4. the paper preset (ResNet-50, 256 px, B = 32, 6 views of 256 x 256) on
#      wgpu, PAPER_STEPS steps: per-phase step times.
# Everything worth keeping goes to $OUT (at most 8 files): check.log,
# default_metrics.jsonl, default_report.md, default_report.json,
# paper_metrics.jsonl, step_times.md.
#
# Knobs (environment): OUT, KIT (.device-kit), DATA (an existing capture),
# CHECK_BUDGET_S (540), FIRST_STEPS (30), PAPER_STEPS (4), SKIP_FULL=1,
# DHM (a dhm binary to use instead of the kit's, e.g. for a local dry run).
set -u -o pipefail
start=$(date +%s)
OUT=${OUT:-/tmp/dhm-device-check}
KIT=${KIT:-.device-kit}
BUDGET=${CHECK_BUDGET_S:-540}
FIRST_STEPS=${FIRST_STEPS:-30}
PAPER_STEPS=${PAPER_STEPS:-4}
SKIP_FULL=${SKIP_FULL:-0}
WORK=${WORK:-/tmp/dhm-device-work}
HAND=assets/hand_model
mkdir -p "$OUT" "$WORK"
exec > >(tee -a "$OUT/check.log") 2>&1

left() { echo $((BUDGET - ($(date +%s) - start))); }
# Seconds for a stage that must leave `$1` s of the budget, at least 10.
upto() { local t=$(( $(left) - $1 )); [ "$t" -lt 10 ] && t=10; echo "$t"; }
say() { echo "[check $(($(date +%s) - start))s] $*"; }

# Loaders, only where the image has none.
if ! ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1'; then
    if compgen -G "$KIT/*.deb" > /dev/null; then
        for f in "$KIT"/*.deb; do dpkg -x "$f" /; done
        ldconfig
        say "unpacked the kit's loader packages"
    else
        say "no libvulkan.so.1 and no loader packages in $KIT"
    fi
fi
for icd in /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json /usr/share/vulkan/icd.d/nvidia_icd.json; do
    if [ -f "$icd" ] && [ -z "${VK_DRIVER_FILES:-}" ]; then export VK_DRIVER_FILES=$icd; fi
done
export CUBECL_AUTOTUNE_LEVEL=${CUBECL_AUTOTUNE_LEVEL:-minimal}

if [ -z "${DHM:-}" ]; then
    DHM=$WORK/dhm
    xz -dc "$KIT/dhm.xz" > "$DHM" || { say "no $KIT/dhm.xz: run cargo xtask device-kit"; exit 2; }
    chmod +x "$DHM"
fi
command -v nvidia-smi > /dev/null && nvidia-smi -L
say "dhm: $("$DHM" --version)"

# 1. Data.
if [ -z "${DATA:-}" ]; then
    DATA=$WORK/data
    if [ ! -f "$DATA/splits.json" ]; then
        say "stage 1: dhm synth (default capture)"
        timeout 240 "$DHM" synth --hand-model "$HAND" --out "$DATA" || { say "synth failed"; exit 1; }
    fi
fi
say "data: $DATA"

run=$WORK/run_default
train=("$DHM" --backend wgpu train --data "$DATA" --hand-model "$HAND" --quiet)

# 2. First steps of the default preset.
say "stage 2: default preset on wgpu, $FIRST_STEPS steps"
rm -rf "$run"
timeout "$(upto 30)" "${train[@]}" --out "$run" --stop-after "$FIRST_STEPS" \
    || say "stage 2 did not finish"
cp "$run/metrics.jsonl" "$OUT/default_metrics.jsonl" 2> /dev/null

summarise() { # jsonl file, label, first step counted
    python3 - "$1" "$2" "$3" << 'EOF' >> "$OUT/step_times.md"
import json, statistics, sys
path, label, first = sys.argv[1], sys.argv[2], int(sys.argv[3])
rows = [json.loads(l) for l in open(path) if l.strip()]
rows = [r for r in rows if r["step"] >= first] or rows
keys = list(rows[0]["times"].keys())
print(f"\n{label}: median of steps {rows[0]['step']}..{rows[-1]['step']} ({len(rows)} steps)\n")
print("| phase | ms |\n|---|---:|")
for k in keys:
    print(f"| {k} | {statistics.median(r['times'][k] for r in rows):.1f} |")
EOF
}
[ -f "$OUT/default_metrics.jsonl" ] && summarise "$OUT/default_metrics.jsonl" "default preset, wgpu" 5

# 3. The whole default training and its evaluation, if it fits.
if [ "$SKIP_FULL" != 1 ] && [ -f "$run/metrics.jsonl" ]; then
    step_ms=$(python3 -c "import json,statistics,sys; r=[json.loads(l) for l in open(sys.argv[1]) if l.strip()]; r=[x for x in r if x['step']>=5] or r; print(int(statistics.median(x['times']['total_ms'] for x in r)))" "$run/metrics.jsonl")
    need=$(( (840 - FIRST_STEPS) * step_ms / 1000 + 90 ))
    if [ "$need" -lt "$(( $(left) - 60 ))" ]; then
        say "stage 3: the rest of the default training (~${need}s at ${step_ms} ms/step) and dhm eval"
        timeout "$(upto 45)" "${train[@]}" --out "$run" --resume && \
            timeout "$(upto 30)" "$DHM" --backend wgpu eval --run "$run" --renders 1 \
            || say "stage 3 did not finish"
        cp "$run/metrics.jsonl" "$OUT/default_metrics.jsonl" 2> /dev/null
        cp "$run/report.md" "$OUT/default_report.md" 2> /dev/null
        cp "$run/report.json" "$OUT/default_report.json" 2> /dev/null
        [ -f "$run/report.md" ] && cat "$run/report.md"
    else
        say "stage 3 skipped: needs ~${need}s at ${step_ms} ms/step, $(left)s left"
    fi
fi

# 4. The paper preset's step.
if [ "$PAPER_STEPS" -gt 0 ] && [ "$(left)" -gt 90 ]; then
    say "stage 4: paper preset on wgpu, $PAPER_STEPS steps"
    prun=$WORK/run_paper
    rm -rf "$prun"
    timeout "$(upto 20)" "${train[@]}" --out "$prun" --preset paper --stop-after "$PAPER_STEPS" \
        || say "stage 4 did not finish"
    cp "$prun/metrics.jsonl" "$OUT/paper_metrics.jsonl" 2> /dev/null \
        && summarise "$OUT/paper_metrics.jsonl" "paper preset, wgpu" 1
else
    say "stage 4 skipped (PAPER_STEPS=$PAPER_STEPS, $(left)s left)"
fi
[ -f "$OUT/step_times.md" ] && cat "$OUT/step_times.md"
say "done"
