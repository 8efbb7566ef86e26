#!/usr/bin/env bash
# The Table 3 CPU study's runner (issue 28): for each env named in $RUNS/envs.txt (one a line,
# read anew after each env), the three invocations of this folder's README, each resumed with
# --resume from its checkpoints when its folder already holds a study, skipped when done.
#
#   git worktree add ../run-table3 e1fd7b9        # the code every folder here ran
#   mkdir -p /work/table3_runs && printf 'hopper\nhalfcheetah\nwalker2d\n' > /work/table3_runs/envs.txt
#   WORKTREE=../run-table3 RUNS=/work/table3_runs nohup nice -n 15 experiments/results/table3_cpu/runner.sh \
#       >> /work/table3_runs/runner.log 2>&1 &
#
# Outputs: $RUNS/<env>{,_constant,_shuffled}/ (copy results.jsonl, study.json and run.log here
# when an arm finishes) and $RUNS/<name>.log. Python is the one on PATH (activate the venv first).
#
# LANES=2 (the default) runs the two controls, one after the other, beside the main invocation;
# LANES=1 runs the three one after another (as hopper ran). On this 2-core machine one training
# program keeps about one core busy (XLA:CPU runs the MJX step's small ops one at a time): with
# one lane the second core sat 43% idle (top), and a second one-core job beside halfcheetah's
# φ_DCN did not slow it measurably (1.79-1.86 s per iteration alone over its first 200, 1.47-1.78
# over each hundred of 500-1100 without an evaluation, with another job beside it).
set -u
WORKTREE=$(cd "${WORKTREE:?the worktree at e1fd7b9}" && pwd)
RUNS=$(cd "${RUNS:?the folder of the outputs and envs.txt}" && pwd)
cd "$WORKTREE"
export PYTHONPATH=$WORKTREE
run() {  # run <out> <flags...>
  local out=$1; shift
  local resume=""
  [ -f "$out/study.json" ] && resume="--resume"
  [ -f "$out/done" ] && { echo "skip $out"; return 0; }
  echo "=== $(date -Is) start $out $resume"
  python experiments/mujoco_delayed.py --preset paper --delay 20 --total-steps 1000000 --seeds 5 --seed-start 100 \
      --eval-envs 16 --checkpoint-every 25 --out "$out" $resume "$@" && touch "$out/done"
  echo "=== $(date -Is) end $out rc=$?"
}
main() {  # the env in $env: its four arms
  run "$RUNS/$env" --envs "$env" --methods none gcn dcn --undelayed-ppo >> "$RUNS/$env.log" 2>&1 || true
}
controls() {  # its two controls, one after the other
  run "$RUNS/${env}_constant" --envs "$env" --methods dcn --shaping.potential-control constant >> "$RUNS/${env}_constant.log" 2>&1 || true
  run "$RUNS/${env}_shuffled" --envs "$env" --methods dcn --shaping.potential-control shuffled >> "$RUNS/${env}_shuffled.log" 2>&1 || true
}
finished() { [ -f "$RUNS/$1/done" ] && [ -f "$RUNS/$1_constant/done" ] && [ -f "$RUNS/$1_shuffled/done" ]; }
while env=$(grep -v '^#' "$RUNS/envs.txt" | while read -r e; do finished "$e" || { echo "$e"; break; }; done) && [ -n "$env" ]; do
  if [ "${LANES:-2}" = 1 ]; then main; controls; else main & controls; wait; fi
  finished "$env" || { echo "$env failed"; break; }
done
echo "runner finished $(date -Is)"
