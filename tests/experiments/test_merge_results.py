"""experiments/merge_results.py: one report rebuilt from several studies' records (the parts of
a study split over calls), its statistics checked against independent arithmetic."""

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import mannwhitneyu

from dcnjax.rl import diagnostics
from dcnjax.studies import records as records_lib, tables

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments"))
import merge_results  # noqa: E402

ITERATIONS = 4


def run(env, method, seed, final, *, delay=20, mu=0.01, control="none", run_s=10.0, budget=300, gae_lambda=None):
    shaping = None if method == "none" else {"operator": method, "pagerank": {"mu": mu}, "potential_control": control}
    returns = np.linspace(0, final, ITERATIONS).tolist()
    return {"env": env, "method": method, "seed": seed, "budget": budget, "final_return": final, "final_train_return": final - 1,
            "eval_returns": returns[1:], "eval_env_steps": [100.0, 200.0, 300.0], "true_returns": returns,
            "env_steps": [0.0, 100.0, 200.0, 300.0], "diagnostics": dict.fromkeys(diagnostics.NAMES, 0.5),
            "metrics": {name: [0.5] * ITERATIONS for name in diagnostics.NAMES},
            "config": {"env": env, "method": method, "delay": delay, "shaping": shaping,
                       **({} if gae_lambda is None else {"gae_lambda": gae_lambda})},
            "timing": {"run_s": run_s, "compile_s": 2.0}, "command": f"python experiments/mujoco_delayed.py --envs {env}",
            "device": "gpu:NVIDIA H100", "commit": "abc123"}


SCORES = {  # env -> method -> final returns of seeds 100..104
    "hopper": {"none": [10, 20, 30, 40, 50], "gcn": [15, 25, 35, 45, 55], "dcn": [60, 70, 20, 80, 90]},
    "walker2d": {"none": [5, 6, 7, 8, 9], "gcn": [9, 9, 9, 9, 9], "dcn": [1, 2, 3, 4, 5]},
}


def write_parts(tmp_path):
    """One folder per env (as one call each would write), an undelayed PPO in hopper's, and an ablation."""
    for env, by_method in SCORES.items():
        runs = [run(env, m, 100 + i, float(v)) for m, vs in by_method.items() for i, v in enumerate(vs)]
        if env == "hopper":
            runs += [run(env, "none", 100 + i, float(v), delay=1) for i, v in enumerate([110, 120, 130, 140, 150])]
        (tmp_path / env).mkdir()
        records_lib.append_records(tmp_path / env / "results.jsonl", runs)
    (tmp_path / "mu").mkdir()
    records_lib.append_records(tmp_path / "mu" / "results.jsonl",
                               [run("hopper", "dcn", 100 + i, float(v), mu=0.1) for i, v in enumerate([1, 2, 3])])
    (tmp_path / "lambda1").mkdir()
    records_lib.append_records(tmp_path / "lambda1" / "results.jsonl",
                               [run("hopper", "none", 100 + i, float(v), gae_lambda=1.0) for i, v in enumerate(LAMBDA1)])
    for control, scores in CONTROLS.items():
        (tmp_path / control).mkdir()
        records_lib.append_records(tmp_path / control / "results.jsonl",
                                   [run("hopper", "dcn", 100 + i, float(v), control=control) for i, v in enumerate(scores)])


CONTROLS = {"constant": [65, 75, 25, 85, 95], "shuffled": [0, 1, 2, 3, 4]}  # hopper's negative controls of φ_DCN
LAMBDA1 = [25, 35, 45, 55, 65]  # hopper's PPO with GAE λ = 1: a variant of the baseline


def merge(tmp_path, *argv):
    merge_results.main(merge_results.tyro.cli(merge_results.Args, args=[str(a) for a in argv]))


def test_the_merged_report_holds_every_part_with_independent_statistics(tmp_path, capsys):
    write_parts(tmp_path)
    records_lib.compress(tmp_path / "walker2d" / "results.jsonl")  # a part committed compressed reads the same
    out = tmp_path / "merged"
    merge(tmp_path, tmp_path / "hopper", tmp_path / "walker2d", "--ablations", tmp_path / "mu", tmp_path / "constant",
          tmp_path / "shuffled", tmp_path / "lambda1", "--out", out)
    text = (out / "table.md").read_text()
    main = text[:text.index("## Probability")]
    header = next(line for line in main.splitlines() if line.startswith("| env |"))
    assert header.startswith("| env | PPO mean | PPO IQM | PPO · delay=1 mean |") and "φ_DCN IQM" in header
    hopper = next(line for line in main.splitlines() if line.startswith("| hopper |"))
    assert hopper.startswith("| hopper | 30.0 [") and "| 130.0 [" in hopper and hopper.endswith("| 5 | 300 |")
    # P(φ_DCN > φ_GCN) on hopper: Mann–Whitney U over the 25 pairs.
    u = mannwhitneyu(SCORES["hopper"]["dcn"], SCORES["hopper"]["gcn"]).statistic / 25
    improvement = text[text.index("## Probability"):text.index("## Beside")]
    assert f"| hopper | {u:.2f} [" in improvement
    assert "| walker2d | 0.00 [0.00, 0.00] |" in improvement  # φ_DCN below φ_GCN in every pair
    walker_u = mannwhitneyu(SCORES["walker2d"]["dcn"], SCORES["walker2d"]["gcn"]).statistic / 25
    assert f"| **all** | {(u + walker_u) / 2:.2f} [" in improvement and "(2 envs)" in improvement
    # The seed's numbers beside ours, and the share of the delay's damage recovered.
    beside = text[text.index("## Beside"):text.index("## Ablations")]
    dcn, ppo, undelayed = np.mean(SCORES["hopper"]["dcn"]), 30.0, 130.0
    assert f"| hopper | 35.0 | 1550.4 | {dcn:.1f} | 2630.6 | 30.0 | 130.0 |" in beside
    assert "| walker2d | 9.0 | 2413.5 | 3.0 | 4620.9 | 7.0 | – |" in beside
    assert "Gym" in beside and "generalized" in beside and "3M steps" in beside
    # The ablation: named by what it changed, tabled beside the main arms of its env; a variant
    # asked whether it beats φ_DCN, a negative control whether each shaped arm beats it, PPO's
    # variant whether it beats PPO and whether each shaped arm beats it.
    ablations = text[text.index("## Ablations"):text.index("## The seed's claims")]
    mu, constant, shuffled = (f"φ_DCN · shaping.{k}" for k in ("pagerank.mu=0.1", "potential_control=constant",
                                                               "potential_control=shuffled"))
    lam = "PPO · gae_lambda=1.0"
    assert f"{mu} mean" in ablations and f"{constant} mean" in ablations and "walker2d" not in ablations
    assert f"{lam} mean" in ablations and "| φ_GCN mean |" in ablations
    header = next(line for line in ablations.splitlines() if line.startswith("| env | P("))
    pairs = [(lam, "PPO"), (mu, "φ_DCN"), ("φ_GCN", lam), ("φ_DCN", lam), ("φ_DCN", constant), ("φ_GCN", constant),
             ("φ_DCN", shuffled), ("φ_GCN", shuffled)]
    assert header == "| env | " + " | ".join(f"P({x} > {y})" for x, y in pairs) + " |"
    scores = {"PPO": SCORES["hopper"]["none"], "φ_GCN": SCORES["hopper"]["gcn"], "φ_DCN": SCORES["hopper"]["dcn"],
              mu: [1, 2, 3], lam: LAMBDA1, constant: CONTROLS["constant"], shuffled: CONTROLS["shuffled"]}
    row = next(line for line in ablations.splitlines() if line.startswith("| hopper | ") and "[" in line
               and line.count("|") == len(pairs) + 2)
    cells = [c.split(" [")[0] for c in row.strip("|").split(" | ")[1:]]
    expected = [mannwhitneyu(scores[x], scores[y]).statistic / (len(scores[x]) * len(scores[y])) for x, y in pairs]
    assert cells == [f"{p:.2f}" for p in expected]
    # The seed's claims: walker2d's φ_DCN is below its φ_GCN in every pair, a "no"; claim 3 rests on
    # PPO and every control of φ_DCN (PPO's variant included), in the ablations' order.
    verdicts = text[text.index("## The seed's claims"):text.index("## The delay gap")]
    assert "| walker2d | 1. φ_DCN beats φ_GCN | **no**: P(φ_DCN > φ_GCN) = 0.00 [0.00, 0.00] |" in verdicts
    claim3 = next(line for line in verdicts.splitlines() if line.startswith("| hopper | 3."))
    named = [part.split(" = ")[0] for part in claim3.split(": ", 1)[1].split("; ")]
    assert named == [f"P(φ_DCN > {y})" for y in ("PPO", lam, constant, shuffled)]
    assert f"P(φ_DCN > {shuffled}) = 1.00 [1.00, 1.00]" in claim3 and "| **all** | 2. φ_DCN beats PPO" in verdicts
    # The share of the delay gap recovered, of the means (walker2d has no undelayed PPO: no row).
    recovered = text[text.index("## The delay gap"):text.index("## Area under")]
    rows = {line.split(" | ")[1]: line for line in recovered.splitlines() if line.startswith("| hopper |")}
    assert list(rows) == [lam, "φ_GCN", "φ_DCN", mu, constant, shuffled] and "walker2d" not in recovered
    share = lambda arm_scores: (np.mean(arm_scores) - ppo) / (undelayed - ppo)
    assert f"| {share(LAMBDA1):.0%} [" in rows[lam]
    assert rows["φ_DCN"].startswith(f"| hopper | φ_DCN | 30.0 | 130.0 | {share(SCORES['hopper']['dcn']):.0%} [")
    assert f"| {share(CONTROLS['shuffled']):.0%} [" in rows[shuffled]  # below PPO: a negative share
    # The area under the evaluation curve: evaluations at 1/3, 2/3 and all of the final return.
    auc = text[text.index("## Area under"):text.index("## Per seed")]
    assert "| hopper | 20.0 [" in auc and f"P(φ_DCN > {constant})" in auc
    seeds = text[text.index("## Per seed"):text.index("## Training")]
    assert "| hopper | PPO | 10.0 | 20.0 | 30.0 | 40.0 | 50.0 |" in seeds
    assert f"| hopper | {mu} | 1.0 | 2.0 | 3.0 | – | – |" in seeds and "| walker2d | φ_GCN | 6.0 | 6.0 | 6.0 | 6.0 | 6.0 |" in seeds
    # Parts: one row per input, their run times added once per program.
    parts = text[text.index("## Parts"):]
    assert "| hopper | hopper | none, gcn, dcn | 5 | gpu:NVIDIA H100 | abc123 | 40 | 8 |" in parts
    assert "Run time of all parts together: 110 s" in parts
    for name in ("curves.png", "ablations.png", "diagnostics.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| hopper | 30.0 [" in capsys.readouterr().out  # printed too


def test_an_undelayed_baseline_is_set_beside_gym_ppo(tmp_path):
    write_parts(tmp_path)
    out = tmp_path / "baseline"
    merge(tmp_path, tmp_path / "walker2d", "--published", "cleanrl_ppo", "--out", out)
    text = (out / "table.md").read_text()
    start = text.index("## Beside Gym PPO")
    section = text[start:text.index("\n## ", start)]
    # 300 steps: CleanRL's figure is at 1M, so none is set beside ours, and the cell says so.
    rows = [line for line in section.splitlines() if line.startswith("| walker2d | PPO |")]
    assert rows == [f"| walker2d | PPO | 300 agent steps | {rows[0].split(' | ')[3]} | none at this budget (theirs: "
                    "2287.95 ± 571.78 at 1,000,000 agent steps) | CleanRL ppo_continuous_action, Gym v4, 3 seeds |"]
    assert rows[0].split(" | ")[3].startswith("7.0 [") and "| walker2d | φ_DCN | 300 agent steps | 3.0 [" in section
    assert "Table 3" not in text
    merge(tmp_path, tmp_path / "walker2d", "--published", "none", "--out", out)
    assert "## Beside" not in (out / "table.md").read_text()


def test_gymnasiums_v5_tasks_stand_beside_the_seeds_rows_of_their_gym_tasks(tmp_path):
    """A study of Gymnasium's Hopper-v5 (EnvPool) merges as an MJX one does: the seed's Hopper
    row beside it, with the caveat of its own family (not Brax's)."""
    (tmp_path / "v5").mkdir()
    records_lib.append_records(tmp_path / "v5" / "results.jsonl", [
        run("Hopper-v5", m, 100 + i, float(v)) for m, vs in SCORES["hopper"].items() for i, v in enumerate(vs)])
    merge(tmp_path, tmp_path / "v5", "--out", tmp_path / "merged_v5")
    text = (tmp_path / "merged_v5" / "table.md").read_text()
    beside = text[text.index("## Beside"):]
    assert f"| Hopper-v5 | 35.0 | 1550.4 | {np.mean(SCORES['hopper']['dcn']):.1f} | 2630.6 | 30.0 |" in beside
    assert "EnvPool" in beside and "generalized" not in beside


def test_bad_inputs_are_refused_in_one_line(tmp_path):
    write_parts(tmp_path)
    with pytest.raises(SystemExit, match="no results.jsonl"):
        merge(tmp_path, tmp_path / "nowhere", "--out", tmp_path / "o")
    with pytest.raises(SystemExit, match="appears twice in the inputs"):
        merge(tmp_path, tmp_path / "hopper", tmp_path / "hopper" / "results.jsonl", "--out", tmp_path / "o")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "results.jsonl").write_text("")
    with pytest.raises(SystemExit, match="holds no records"):
        merge(tmp_path, tmp_path / "empty", "--out", tmp_path / "o")
    assert not (tmp_path / "o" / "table.md").exists()


def test_a_single_study_keeps_plain_method_names():
    runs = [run("hopper", m, s, float(s)) for m in ("none", "dcn") for s in range(3)]
    assert {r["arm"] for r in tables.label_arms(runs)} == {"PPO", "φ_DCN"}


def test_controls_trained_beside_the_methods_are_tabled_as_ablations(tmp_path):
    """A part whose controls were trained in its own folder (--constant-phi, --ppo-gae-lambdas:
    records with a ``variant``) merges to the same tables as the controls given as --ablations."""
    write_parts(tmp_path)
    apart = tmp_path / "apart"
    merge(tmp_path, tmp_path / "hopper", "--ablations", tmp_path / "constant", tmp_path / "lambda1", "--out", apart)
    together = tmp_path / "together"
    together.mkdir()
    variants = {"constant": "shaping.potential_control=constant", "lambda1": "gae_lambda=1.0"}
    runs = records_lib.read_records(tmp_path / "hopper" / "results.jsonl")
    for folder, variant in variants.items():
        runs += [{**r, "variant": variant} for r in records_lib.read_records(tmp_path / folder / "results.jsonl")]
    records_lib.append_records(together / "results.jsonl", runs)
    merge(tmp_path, together, "--out", tmp_path / "merged")
    section = lambda text, start, end: text[text.index(start):text.index(end)]
    a, b = (out.joinpath("table.md").read_text() for out in (apart, tmp_path / "merged"))
    for start, end in (("## Ablations", "## The seed's claims"), ("## The seed's claims", "## The delay gap"),
                       ("## The delay gap", "## Area under")):
        assert section(a, start, end) == section(b, start, end)
    assert "P(φ_DCN > φ_DCN · shaping.potential_control=constant)" in section(b, "## The seed's claims", "## The delay gap")
    # The controls are not main arms: the main table has no column of theirs.
    assert "## Ablations" in b and section(b, "# ", "## Probability").count("gae_lambda") == 0


def test_the_final_records_alone_make_the_same_table(tmp_path, capsys):
    write_parts(tmp_path)
    parts = ("hopper", "walker2d", "mu", "constant", "shuffled", "lambda1")
    argv = lambda out: [tmp_path / "hopper", tmp_path / "walker2d", "--ablations",
                        *(tmp_path / p for p in parts[2:]), "--out", out]
    merge(tmp_path, *argv(tmp_path / "full"))
    for part in parts:  # the full records moved out of the tree, their final records left
        records_lib.write_final(tmp_path / part / "results.jsonl")
        (tmp_path / part / "results.jsonl").unlink()
    merge(tmp_path, *argv(tmp_path / "final"))
    assert "figures left as they are" in capsys.readouterr().out
    assert (tmp_path / "final" / "table.md").read_text() == (tmp_path / "full" / "table.md").read_text()
    assert not list((tmp_path / "final").glob("*.png"))


def test_the_seeds_table3_stands_beside_ours_only_where_every_env_is_one_of_its_tasks():
    runs = lambda *envs: [run(env, "dcn", 100, 1.0) for env in envs]
    assert merge_results.published_tables("auto", runs("hopper", "Walker2d-v5")) == "seed_table3"
    assert merge_results.published_tables("auto", runs("minatar-breakout")) is None
    assert merge_results.published_tables("auto", runs("hopper", "minatar-breakout")) is None
    assert merge_results.published_tables("none", runs("hopper")) is None
    assert merge_results.published_tables("cleanrl_ppo", runs("minatar-breakout")) == "cleanrl_ppo"
