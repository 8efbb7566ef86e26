#!/usr/bin/env bash
# Issue 52's CPU pass: MinAtar Breakout and Seaquest, the study's five arms at --preset minatar_cpu
# (64 envs × 128 steps × 40 updates = 327,680 env steps a run), evaluation seeds 100–104; PPO, φ_GCN,
# φ_DCN and φ_DCN with a constant Φ, and φ_DCN with a shuffled Φ (the GPU queue's minatar_* steps at the
# CPU's budget), one program an arm of 5 seeds: a program of all four arms' 20 runs held over 20 GB of this
# 24 GB machine (the OOM killer ended it beside the Table 3 study, 2026-12-25). Resumable as table3_v5/run.sh is: a part with a
# table.md is done, one with checkpoints is resumed, one whose state is committed (state/<part>.tar.gz,
# or a "COMMIT PATH" line of state/history.txt once it left the tree) starts from it.
# Usage: bash experiments/results/minatar_cpu/run.sh OUT_ROOT [PART ...]   (default: every part, in order)
#        bash experiments/results/minatar_cpu/run.sh --save OUT_ROOT STATE_DIR   (each unfinished part's state)
#        bash experiments/results/minatar_cpu/run.sh --status OUT_ROOT
set -euo pipefail
PY=${PYTHON:-python}
HERE=$(cd "$(dirname "$0")" && pwd)
if [ "${1:-}" = "--status" ]; then exec $PY -m dcnjax.studies.status "${2:?usage: run.sh --status OUT_ROOT}"; fi
if [ "${1:-}" = "--save" ]; then
  exec $PY -m dcnjax.studies.archive save "${2:?usage: run.sh --save OUT_ROOT STATE_DIR}" "${3:?usage: run.sh --save OUT_ROOT STATE_DIR}"
fi
OUT=${1:?usage: run.sh OUT_ROOT [PART ...]}; shift
STUDY="experiments/mujoco_delayed.py --preset minatar_cpu --seeds 5 --seed-start 100 --checkpoint-every 4 --no-progress"
MAIN="--methods none gcn dcn --constant-phi dcn"
SHUFFLED="--methods dcn --shaping.potential-control shuffled"
declare -A PARTS=(
  [breakout]="--envs minatar-breakout $MAIN" [breakout_shuffled]="--envs minatar-breakout $SHUFFLED"
  [seaquest]="--envs minatar-seaquest $MAIN" [seaquest_shuffled]="--envs minatar-seaquest $SHUFFLED"
)
ORDER=(breakout breakout_shuffled seaquest seaquest_shuffled)
[ $# -gt 0 ] && ORDER=("$@")
for part in "${ORDER[@]}"; do
  [ -n "${PARTS[$part]+x}" ] || { echo "unknown part $part; parts: breakout breakout_shuffled seaquest seaquest_shuffled" >&2; exit 2; }
done
mkdir -p "$OUT"
for part in "${ORDER[@]}"; do
  dir="$OUT/$part" resume="" state="$HERE/state/$part.tar.gz"
  if [ -f "$dir/table.md" ] || [ -f "$HERE/$part/table.md" ]; then echo "$part: done"; continue; fi
  if [ ! -d "$dir" ] && [ ! -f "$state" ] && [ -f "$HERE/state/history.txt" ]; then
    line=$(grep " experiments/results/minatar_cpu/state/$part.tar.gz$" "$HERE/state/history.txt" | tail -n 1 || true)
    if [ -n "$line" ]; then state="$OUT/$part.state.tar.gz"; git -C "$HERE" show "${line%% *}:${line#* }" > "$state"; fi
  fi
  if [ ! -d "$dir" ] && [ -f "$state" ]; then $PY -m dcnjax.studies.archive unpack "$state" "$OUT" > /dev/null; fi
  [ -d "$dir/checkpoints" ] && resume="--resume"
  echo "$part: $(date -u +%H:%M) ${resume:-start}"
  $PY $STUDY ${PARTS[$part]} --out "$dir" $resume >> "$OUT/$part.log" 2>&1
done
