"""The examples run, at a tiny budget, and say what they promise."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look themselves up there
    spec.loader.exec_module(module)
    return module


def test_sb3_ppo_on_delayed_hopper_with_and_without_the_shaping(capsys, tmp_path):
    example = load("sb3_delayed_hopper")
    out = tmp_path / "sb3.jsonl"
    records = example.main(example.Args(total_steps=512, n_steps=256, eval_episodes=1, out=out))
    table = capsys.readouterr().out
    runs = {r["run"]: r for r in records}
    assert set(runs) == {"PPO", "PPO + φ_DCN"} and len(records) == 2
    assert all(np.isfinite(r["true_return"]) for r in records)
    # the shaped run refit once per SB3 rollout; the plain one has no shaper
    assert [fit["fit"] for fit in runs["PPO + φ_DCN"]["fits"]] == [1, 2] and not runs["PPO"]["fits"]
    assert np.isfinite(runs["PPO + φ_DCN"]["fits"][-1]["potential_return_spearman"])
    assert "| PPO + φ_DCN | 1 |" in table and "| PPO | 1 |" in table
    assert [json.loads(line)["run"] for line in out.read_text().splitlines()] == ["PPO", "PPO + φ_DCN"]
