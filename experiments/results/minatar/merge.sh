#!/usr/bin/env bash
# Issue 52's GPU study, merged: each game's report from the GPU queue's folders that are in
# (<game>_100, <game>_105: PPO, φ_GCN, φ_DCN and the constant Φ; <game>_shuffled_100/_105: the
# shuffled Φ), into <game>/, and every game together into all/ (per game and, stratified over the
# games, each claim's verdict). Nothing is trained; the records are only read. Rerun as steps land.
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
    [ -f "$R/${game}_$seeds/table.md" ] && main+=("$R/${game}_$seeds")
    [ -f "$R/${game}_shuffled_$seeds/table.md" ] && shuffled+=("$R/${game}_shuffled_$seeds")
  done
  [ ${#main[@]} -gt 0 ] || { echo "$game: no folder in yet"; continue; }
  echo "$game: ${main[*]} ${shuffled[*]}"
  $PY experiments/merge_results.py "${main[@]}" ${shuffled[@]+--ablations "${shuffled[@]}"} --out "$R/$game" \
      --title "MinAtar ${TITLE[$game]} (20M env steps, not Atari): return of the final policy" > /dev/null
  all_main+=("${main[@]}") all_shuffled+=(${shuffled[@]+"${shuffled[@]}"}) games=$((games + 1))
done
[ $games -gt 1 ] || exit 0  # one game: its own report is all there is
$PY experiments/merge_results.py "${all_main[@]}" ${all_shuffled[@]+--ablations "${all_shuffled[@]}"} --out "$R/all" \
    --title "MinAtar's games (20M env steps, not Atari): return of the final policy" > /dev/null
echo "wrote $R/<game>/ and $R/all/"
