"""The examples run, at a tiny budget, and say what they promise."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from dcnjax.studies import records as records_io

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look themselves up there
    spec.loader.exec_module(module)
    return module


def test_sb3_ppo_on_delayed_hopper_with_the_shaping_and_its_controls(capsys, tmp_path):
    example = load("sb3_delayed_hopper")
    out = tmp_path / "sb3.jsonl"
    records = example.main(example.Args(total_steps=512, n_steps=256, eval_episodes=1, out=out, seeds=(0, 1)))
    table = capsys.readouterr().out
    runs = {(r["run"], r["seed"]): r for r in records}
    names = ["PPO", "PPO + φ_DCN", "PPO + constant Φ", "PPO + shuffled Φ", "PPO, undelayed"]
    assert sorted(runs) == sorted((n, s) for n in names for s in (0, 1)) and len(records) == 10
    assert all(np.isfinite(r["true_return"]) for r in records)
    # the shaped runs refit once per SB3 rollout; the plain ones have no shaper
    for name in names:
        assert [fit["fit"] for fit in runs[name, 0]["fits"]] == ([1, 2] if example.RUNS[name].control else [])
    assert np.isfinite(runs["PPO + φ_DCN", 0]["fits"][-1]["potential_return_spearman"])
    constant = runs["PPO + constant Φ", 0]["fits"][-1]
    assert constant["potential_std"] == pytest.approx(0.0, abs=1e-6)  # one Φ at every node: it ranks nothing
    assert "| PPO + φ_DCN | 2 |" in table and "| PPO, undelayed | 2 |" in table and "ahead on" in table
    assert "| share of the delay gap recovered |" in table and "| seed 0 | seed 1 |" in table
    assert [json.loads(line)["run"] for line in out.read_text().splitlines()] == [r["run"] for r in records]
    with pytest.raises(SystemExit, match="unknown run"):
        example.main(example.Args(runs=("PPO + ψ",)))
    with pytest.raises(SystemExit, match=r"--out names the plain records file \(sb3.jsonl\)"):
        example.main(example.Args(out=Path("sb3.jsonl.xz")))  # appending would write plain lines into it


def test_records_are_written_as_runs_end_and_resume_trains_only_the_missing(monkeypatch, tmp_path, capsys):
    example = load("sb3_delayed_hopper")
    out = tmp_path / "sb3.jsonl"
    tiny = dict(total_steps=256, n_steps=128, eval_episodes=1, out=out, seeds=(3,))
    trained, train = [], example.train

    def spy(args, run, seed):  # main looks train up in the module: count what it trains
        trained.append((run, seed))
        if len(trained) == 2 and not args.resume:
            raise KeyboardInterrupt  # the invocation is stopped during its second run
        return train(args, run, seed)

    monkeypatch.setattr(example, "train", spy)
    with pytest.raises(KeyboardInterrupt):
        example.main(example.Args(runs=("PPO", "PPO, undelayed", "PPO + constant Φ"), **tiny))
    first = out.read_text().splitlines()
    assert [json.loads(line)["run"] for line in first] == ["PPO"]  # the run that ended is on disk
    assert json.loads(first[0])["n_steps"] == 128 and json.loads(first[0])["eval_episodes"] == 1

    with pytest.raises(SystemExit, match="already holds 1 of these runs.*--resume"):  # nothing is trained twice
        example.main(example.Args(runs=("PPO", "PPO, undelayed"), **tiny))
    assert out.read_text().splitlines() == first

    trained.clear()
    records = example.main(example.Args(runs=("PPO", "PPO, undelayed", "PPO + constant Φ"), resume=True, **tiny))
    assert trained == [("PPO, undelayed", 3), ("PPO + constant Φ", 3)]
    lines = out.read_text().splitlines()
    assert lines[0] == first[0] and [json.loads(line)["run"] for line in lines[1:]] == ["PPO, undelayed", "PPO + constant Φ"]
    assert records[0] == json.loads(first[0]) and [r["run"] for r in records] == ["PPO", "PPO, undelayed", "PPO + constant Φ"]
    assert "1 of 3 runs already in" in capsys.readouterr().out

    # Kept compressed (as the committed records are), the file is read where it was: nothing is retrained.
    packed = records_io.compress(out)
    trained.clear()
    again = example.main(example.Args(runs=("PPO", "PPO, undelayed", "PPO + constant Φ"), resume=True, **tiny))
    assert trained == [] and again == [json.loads(line) for line in lines] and packed.is_file() and not out.exists()

    # Records of other settings are not these runs: a longer budget trains its own, appended to the old ones.
    trained.clear()
    example.main(example.Args(**{**tiny, "total_steps": 384}, runs=("PPO",)))
    assert trained == [("PPO", 3)]
    assert out.read_text().splitlines()[:3] == lines and not packed.exists()
