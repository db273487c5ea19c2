#!/usr/bin/env bash
# Two chunk trainings sharing the machine's cores, against one alone, per OpenMP wait policy and
# thread count: benchmarks/train.py on a 20-frame synthetic chunk, `small`, 200 steps, torch backend.
#     bash benchmarks/shared_cores.sh > benchmarks/results/shared-cores/shared_cores.txt
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
train() {  # $@: environment assignments; prints the training's seconds
    env "$@" SPLATLABEL_NATIVE_RENDER=off "$PY" benchmarks/train.py --frames 20 --steps 200 \
        --preset small 2>&1 | grep -o "200 steps: [0-9.]* s" | grep -o "[0-9.]* s$"
}
pair() {  # two trainings started together
    local a b
    a=$(mktemp) b=$(mktemp)
    train "$@" > "$a" & train "$@" > "$b" & wait
    echo "$(cat "$a") | $(cat "$b")"
}
echo "# $(date -u '+%Y-%m-%d %H:%M UTC'), $(nproc) cores, load before: $(cut -d' ' -f1-3 /proc/loadavg)"
for setting in "OMP_NUM_THREADS=2" "OMP_NUM_THREADS=2 OMP_WAIT_POLICY=PASSIVE" "OMP_NUM_THREADS=1"; do
    # shellcheck disable=SC2086
    echo "${setting}: alone $(train $setting); pair $(pair $setting)"
done
