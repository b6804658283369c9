# Shared by the PyTorch comparison scripts (sourced, not run): the scratch
# virtual environment with a torch CPU wheel from the package registry,
# the allocator and thread settings both sides run under, and a bench
# builder. DHM_TORCH_VENV picks the environment's folder (default
# target/torch-venv).
venv="${DHM_TORCH_VENV:-target/torch-venv}"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet torch
fi
export MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=2147483647 \
    MALLOC_TOP_PAD_=268435456 OMP_NUM_THREADS=2 OMP_WAIT_POLICY=ACTIVE

# bench_binary CRATE BENCH: builds the bench (dev profile) and prints its path.
bench_binary() {
    local path
    path=$(cargo bench --profile dev -p "$1" --bench "$2" --no-run 2>&1 |
        sed -n "s/.*Executable benches\/$2.rs (\(.*\))/\1/p")
    [ -n "$path" ] || { echo "could not build the $2 bench of $1" >&2; return 1; }
    echo "$path"
}
