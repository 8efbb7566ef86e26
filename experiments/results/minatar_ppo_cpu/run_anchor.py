"""The anchor's side of this folder's match: pgx's examples/minatar-ppo/train.py (unchanged,
fetched into an ignored folder) at the minatar_cpu budget, seeds one after another, each
evaluation line timed as printed (benchmarks/minatar_throughput.py's run_anchor), one JSON
record a seed appended to --out.

    python experiments/results/minatar_ppo_cpu/run_anchor.py --python VENV/bin/python \\
        --script .anchor/train.py --pythonpath .anchor/stub --seeds 0 1 2 3 4 --out anchor.jsonl
"""

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT / "benchmarks"))

import minatar_throughput as bench  # noqa: E402

GEOMETRY = ["env_name=minatar-breakout", "num_envs=64", "num_steps=128", "minibatch_size=1024",
            "total_timesteps=327680", "num_eval_envs=32"]  # --preset minatar_cpu's


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--python", required=True)
    p.add_argument("--script", required=True)
    p.add_argument("--pythonpath", default="")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--out", required=True)
    a = p.parse_args()
    env = bench.anchor_environment(bench.Args(anchor_pythonpath=a.pythonpath))
    versions = bench.anchor_versions(a.python, env)
    for seed in a.seeds:
        command = [a.python, a.script, *GEOMETRY, f"seed={seed}"]
        r = bench.run_anchor(command, env, timeout=3600)
        record = {"seed": seed, "command": ["python", Path(a.script).name, *command[2:]], "versions": versions,
                  "sha256": bench.sha256(a.script), "final_eval_R": r["final_eval_R"], "updates": r["updates"],
                  "startup_s": r["startup_s"], "train_s": r["train_s"], "steps_per_s": r["steps_per_s"],
                  "wall_s": r["wall_s"], "evals": r["logs"]}
        with open(a.out, "a") as f:
            f.write(json.dumps(record) + "\n")
        print(f"seed {seed}: final eval_R {r['final_eval_R']:.3f}, {r['wall_s']:.0f} s", flush=True)


if __name__ == "__main__":
    main()
