#!/usr/bin/env bash
# Issue 41's study, in its order, resumable: each part is one command and one folder; a part with
# a table.md (in OUT_ROOT or committed beside this script) is done, one with checkpoints is resumed
# (--resume), any other is started. A part not yet in OUT_ROOT whose state is committed
# (state/<part>.tar.gz beside this script, or a line "COMMIT PATH" of state/history.txt naming the
# commit that holds it, once it has left the tree) starts from it.
# Usage: [JOBS=2] bash experiments/results/table3_v5/run.sh OUT_ROOT [PART ...]   (default: every part,
#            in order, JOBS at a time: 1 unless set)
#        bash experiments/results/table3_v5/run.sh --save OUT_ROOT STATE_DIR
#            packs each unfinished part's state (its records and newest checkpoints) into
#            STATE_DIR/<part>.tar.gz, to commit under state/ (safe beside the running study); to keep
#            the tree slim, a later commit may remove it and add "COMMIT PATH" to state/history.txt
#        bash experiments/results/table3_v5/run.sh --status OUT_ROOT
#            where each part stands: iterations, rate, time left, each arm's last-100 score
#            (dcnjax.studies.status; reads only, safe beside the running study)
set -euo pipefail
PY=${PYTHON:-python}
HERE=$(cd "$(dirname "$0")" && pwd)
if [ "${1:-}" = "--status" ]; then
  exec $PY -m dcnjax.studies.status "${2:?usage: run.sh --status OUT_ROOT}"
fi
if [ "${1:-}" = "--save" ]; then
  exec $PY -m dcnjax.studies.archive save "${2:?usage: run.sh --save OUT_ROOT STATE_DIR}" "${3:?usage: run.sh --save OUT_ROOT STATE_DIR}"
fi
OUT=${1:?usage: run.sh OUT_ROOT [PART ...]}
shift
STUDY="experiments/mujoco_delayed.py --total-steps 3000000 --delay 20 --no-progress"
REF="--preset reference"
OURS="--preset paper --eval-envs 16"
declare -A PARTS=(
  # 1. Hopper-v5, reference block, 10 seeds
  [hopper_reference_main]="$REF --envs Hopper-v5 --methods none gcn dcn --undelayed-ppo --share-programs --seeds 10 --seed-start 100"
  [hopper_reference_constant]="$REF --envs Hopper-v5 --methods dcn --shaping.potential-control constant --seeds 10 --seed-start 100"
  [hopper_reference_lambda1]="$REF --envs Hopper-v5 --methods none --gae-lambda 1.0 --seeds 10 --seed-start 100"
  # 2.–3. Walker2d-v5 and HalfCheetah-v5, reference block, 5 seeds: the block's six arms in one program
  # (the constant-Φ control and λ = 1 as arms, dcnjax.rl.arms): a program's fixed cost an iteration
  # is paid once, not three times (README, plan)
  [walker2d_reference]="$REF --envs Walker2d-v5 --methods none gcn dcn --undelayed-ppo --constant-phi dcn --ppo-gae-lambdas 1.0 --share-programs --seeds 5 --seed-start 100"
  [halfcheetah_reference]="$REF --envs HalfCheetah-v5 --methods none gcn dcn --undelayed-ppo --constant-phi dcn --ppo-gae-lambdas 1.0 --share-programs --seeds 5 --seed-start 100"
  # 4. Hopper-v5, our block, 5 seeds, its three arms in one program
  [hopper_ours]="$OURS --envs Hopper-v5 --methods none dcn --constant-phi dcn --share-programs --seeds 5 --seed-start 100"
  # 5. Swimmer-v5, Ant-v5, Humanoid-v5 (issue 50), reference block, 5 seeds: steps 2-3's six arms in one program
  [swimmer_reference]="$REF --envs Swimmer-v5 --methods none gcn dcn --undelayed-ppo --constant-phi dcn --ppo-gae-lambdas 1.0 --share-programs --seeds 5 --seed-start 100"
  [ant_reference]="$REF --envs Ant-v5 --methods none gcn dcn --undelayed-ppo --constant-phi dcn --ppo-gae-lambdas 1.0 --share-programs --seeds 5 --seed-start 100"
  [humanoid_reference]="$REF --envs Humanoid-v5 --methods none gcn dcn --undelayed-ppo --constant-phi dcn --ppo-gae-lambdas 1.0 --share-programs --seeds 5 --seed-start 100"
)
ORDER=(hopper_reference_main hopper_reference_constant hopper_reference_lambda1
       walker2d_reference halfcheetah_reference hopper_ours
       swimmer_reference ant_reference humanoid_reference)
PARTS_IN_ORDER=("${ORDER[@]}")
[ $# -gt 0 ] && ORDER=("$@")
# JOBS parts at a time, in ORDER (default 1: one after another). Two 10-run parts side by side step
# 1.76x the env steps/s of one alone on these 2 cores (2026-12-24; README): a part's program is bound
# by its 2,048 sequential callbacks a batch and leaves a core idle. Each part holds a lock
# (OUT_ROOT/<part>.lock, flock) while it runs, so no part is ever run twice at once.
JOBS=${JOBS:-1}
run_part() {
  local part=$1 dir="$OUT/$1" resume=""
  if [ -f "$dir/table.md" ] || [ -f "$HERE/$part/table.md" ]; then echo "$part: done"; return 0; fi
  exec 9> "$OUT/$part.lock"
  if ! flock -n 9; then echo "$part: already running (its lock is held), skipped"; return 0; fi
  local state="$HERE/state/$part.tar.gz"
  if [ ! -d "$dir" ] && [ ! -f "$state" ] && [ -f "$HERE/state/history.txt" ]; then
    # a state committed, then taken out of the tree (which stays slim: issue 51): from git's history
    local line
    line=$(grep " experiments/results/table3_v5/state/$part.tar.gz$" "$HERE/state/history.txt" | tail -n 1 || true)
    if [ -n "$line" ]; then
      state="$OUT/$part.state.tar.gz"
      git -C "$HERE" show "${line%% *}:${line#* }" > "$state"
    fi
  fi
  if [ ! -d "$dir" ] && [ -f "$state" ]; then
    $PY -m dcnjax.studies.archive unpack "$state" "$OUT" > /dev/null
  fi
  [ -d "$dir/checkpoints" ] && resume="--resume"
  echo "$part: $(date -u +%H:%M) ${resume:-start}"
  $PY $STUDY ${PARTS[$part]} --out "$dir" $resume >> "$OUT/$part.log" 2>&1
}
mkdir -p "$OUT"
for part in "${ORDER[@]}"; do
  [ -n "${PARTS[$part]+x}" ] || { echo "unknown part $part; parts: ${PARTS_IN_ORDER[*]}" >&2; exit 2; }
done
for part in "${ORDER[@]}"; do  # each part in the background, at most JOBS at once
  while [ "$(jobs -rp | wc -l)" -ge "$JOBS" ]; do wait -n || { echo "a part failed; starting no more" >&2; wait; exit 1; }; done
  run_part "$part" &
done
status=0
while [ "$(jobs -rp | wc -l)" -gt 0 ]; do wait -n || status=1; done
exit $status
