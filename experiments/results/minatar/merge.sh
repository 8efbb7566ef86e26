#!/usr/bin/env bash
# Issue 52's GPU study, merged: each game's report from the GPU queue's folders that are in, into
# <game>/, and every game's together into all/ (per game and, stratified over the games, each
# claim's verdict). A block of seeds enters when both its folders are in (<game>_100: PPO, φ_GCN,
# φ_DCN and the constant Φ on seeds 100–104, and <game>_shuffled_100: the shuffled Φ on the same
# seeds; likewise 105), so every arm of a report has the same seeds: interim with one block, the
# study's 10 seeds with both. Nothing is trained; the records are only read. Rerun as steps land.
# Usage: bash experiments/results/minatar/merge.sh
set -euo pipefail
PY=${PYTHON:-python}
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../../.." && pwd)
cd "$ROOT"
R=experiments/results/minatar
declare -A TITLE=([breakout]=Breakout [space_invaders]="Space Invaders" [asterix]=Asterix [seaquest]=Seaquest
                  [freeway]=Freeway)
all_main=() all_shuffled=() games=0
for game in breakout space_invaders asterix seaquest freeway; do
  main=() shuffled=()
  for seeds in 100 105; do
    if [ -f "$R/${game}_$seeds/table.md" ] && [ -f "$R/${game}_shuffled_$seeds/table.md" ]; then
      main+=("$R/${game}_$seeds") shuffled+=("$R/${game}_shuffled_$seeds")
    elif [ -f "$R/${game}_$seeds/table.md" ] || [ -f "$R/${game}_shuffled_$seeds/table.md" ]; then
      echo "$game: seeds $seeds wait for their other folder"
    fi
  done
  [ ${#main[@]} -gt 0 ] || { echo "$game: no block of seeds in yet"; continue; }
  echo "$game: ${main[*]} ${shuffled[*]}"
  $PY experiments/merge_results.py "${main[@]}" --ablations "${shuffled[@]}" --out "$R/$game" \
      --title "MinAtar ${TITLE[$game]} (20M env steps, not Atari): return of the final policy" > /dev/null
  all_main+=("${main[@]}") all_shuffled+=("${shuffled[@]}") games=$((games + 1))
done
[ $games -gt 1 ] || exit 0  # one game: its own report is all there is
$PY experiments/merge_results.py "${all_main[@]}" --ablations "${all_shuffled[@]}" --out "$R/all" \
    --title "MinAtar's games (20M env steps, not Atari): return of the final policy" > /dev/null
echo "wrote $R/<game>/ and $R/all/"
