"""Tables of a study's records (dcnjax.studies.tables): the final return's window, Table 3's layout and
the diagnostics table."""

import numpy as np
import pytest

from dcnjax.rl import diagnostics
from dcnjax.studies import stats, tables


def test_final_train_return_is_the_mean_over_the_episodes_of_the_last_tenth():
    episodes = np.array([1, 0, 2, 0, 0, 0, 0, 0, 1, 3, 2, 2, 0, 0, 0, 0, 0, 0, 1, 1], float)
    sums = episodes * np.arange(20)  # every episode ending in iteration i returned i
    # The last 10% of 20 iterations: 18 and 19, one episode each.
    assert tables.final_train_return(sums, episodes) == pytest.approx((18 + 19) / 2)
    # None ended in the last tenth: the iterations from the last one in which any did.
    late_none = episodes.copy()
    late_none[-2:] = 0
    assert tables.final_train_return(late_none * np.arange(20), late_none) == pytest.approx(11.0)
    assert np.isnan(tables.final_train_return(np.zeros(5), np.zeros(5)))  # no episode ever ended
    assert tables.final_train_return(np.array([6.0]), np.array([3.0])) == 2.0  # one iteration: itself


def record(env, method, seed, final, diagnostic=0.5):
    return {"env": env, "method": method, "seed": seed, "final_return": final, "env_steps": [100, 200],
            "diagnostics": {name: diagnostic for name in diagnostics.NAMES}}


def test_results_table_has_a_row_per_env_and_mean_and_iqm_per_method():
    records = [record("hopper", m, s, 10.0 * i + s) for i, m in enumerate(("none", "dcn")) for s in range(3)]
    records.append(record("ant", "dcn", 0, float("nan")))  # a seed with no finished episode
    table = tables.results_table(records)
    lines = table.splitlines()
    assert lines[0] == "| env | PPO mean | PPO IQM | φ_DCN mean | φ_DCN IQM | seeds | steps |"
    assert lines[2].startswith("| hopper | 1.0 [") and "| 11.0 [" in lines[2] and lines[2].endswith("| 3 | 200 |")
    assert lines[3] == "| ant | – | – | – | – | 0 | 200 |"  # no PPO run; the φ_DCN seed has no return, counted as 0 seeds
    assert "φ_GCN" not in table  # methods without records get no columns


def test_diagnostics_table_leaves_out_plain_ppo():
    records = [record("hopper", "none", 0, 1.0), record("hopper", "dcn", 0, 2.0, 0.25), record("hopper", "dcn", 1, 4.0, 0.75)]
    table = tables.diagnostics_table(records, with_return=True)
    header, _, *rows = table.splitlines()
    assert header == "| env | method | " + " | ".join(diagnostics.NAMES) + " | final return |"
    assert rows == ["| hopper | φ_DCN | " + " | ".join(["0.500 [0.250, 0.750]"] * len(diagnostics.NAMES)) + " | 3.0 |"]
    by_variant = tables.diagnostics_table([dict(r, variant="v") for r in records], row=("variant", "method"))
    assert by_variant.splitlines()[2].startswith("| v | φ_DCN | 0.500")


def test_final_diagnostics_average_the_last_tenth_and_skip_nan():
    n = 20
    metrics = {name: np.arange(n, dtype=float) for name in diagnostics.NAMES}
    first = diagnostics.NAMES[0]
    metrics[first] = np.full(n, np.nan)
    metrics[diagnostics.NAMES[1]][-1] = np.nan
    final = tables.final_diagnostics(metrics)
    assert np.isnan(final[first]) and final[diagnostics.NAMES[1]] == 18.0 and final[diagnostics.NAMES[2]] == 18.5


def test_label_arms_names_runs_by_the_settings_they_changed():
    cfg = {"env": "hopper", "method": "dcn", "delay": 20, "shaping": {"delta": 0.5, "pagerank": {"mu": 0.01}}}
    ppo = {"env": "hopper", "method": "none", "delay": 20, "shaping": None}
    run = lambda config, seed: {"env": config["env"], "method": config["method"], "seed": seed, "config": config,
                                "final_return": float(seed), "env_steps": [1],
                                "diagnostics": dict.fromkeys(diagnostics.NAMES, 0.5)}
    mu = {**cfg, "shaping": {"delta": 0.5, "pagerank": {"mu": 0.1}}}
    records = ([run(cfg, s) for s in range(3)] + [run(mu, 9)] + [run(ppo, s) for s in range(3)]
               + [run({**ppo, "delay": 1}, s) for s in range(2)] + [run({**cfg, "env": "ant"}, 0)])
    labelled = tables.label_arms(records)
    assert [r["arm"] for r in labelled] == ["φ_DCN"] * 3 + ["φ_DCN · shaping.pagerank.mu=0.1"] + ["PPO"] * 3 + [
        "PPO · delay=1"] * 2 + ["φ_DCN"]  # ant's only φ_DCN config is its own reference
    assert "arm" not in records[0]  # copies, the records are left as they were
    # In memory a config holds tuples, read back from JSON lists: the same settings.
    assert tables.label_arms([run({**cfg, "hidden": (64, 64)}, 0)], reference=[run({**cfg, "hidden": [64, 64]}, 1)])[0][
        "arm"] == "φ_DCN"
    assert tables.arms(labelled) == ["PPO", "PPO · delay=1", "φ_DCN", "φ_DCN · shaping.pagerank.mu=0.1"]
    # Against another reference (the main study's runs only), every ablation is labelled.
    alone = tables.label_arms([run(mu, 9)], reference=records[:3])
    assert alone[0]["arm"] == "φ_DCN · shaping.pagerank.mu=0.1"
    # The tables group by arm: the undelayed PPO is its own column, not pooled with PPO.
    header = tables.results_table(labelled).splitlines()[0]
    assert "| PPO mean | PPO IQM | PPO · delay=1 mean |" in header
    assert tables.diagnostics_table(labelled).count("φ_DCN · shaping.pagerank.mu=0.1") == 1


def test_a_run_is_scored_by_its_last_evaluation_or_the_mean_of_all():
    run = {"final_return": 3.0, "final_train_return": 2.0, "eval_returns": [1.0, 2.0, 6.0], "last100_return": 4.0}
    assert [tables.score(run, f) for f in tables.SCORES] == [3.0, 3.0, 2.0, 4.0]
    # a record from before the last-100 score was kept reads it from its metrics, or has none
    older = {k: v for k, v in run.items() if k != "last100_return"}
    assert tables.score({**older, "metrics": {"recent_return": [1.0, 5.0]}}, "last100_return") == 5.0
    assert np.isnan(tables.score({**older, "metrics": {}}, "last100_return"))
    assert np.isnan(tables.score({"eval_returns": []}, "eval_auc"))  # no evaluation, no area
    with pytest.raises(ValueError, match="unknown score 'auc'"):
        tables.score(run, "auc")
    control = lambda c: {"config": {"shaping": {"potential_control": c}}}
    assert tables.is_control(control("constant")) and not tables.is_control(control("none"))
    assert not tables.is_control({"config": {"shaping": None}})  # plain PPO


def test_a_claims_verdict_needs_every_comparison_above_even():
    e = lambda low, high: stats.Estimate(value=(low + high) / 2, low=low, high=high)
    assert tables.verdict([e(0.6, 0.9), e(0.51, 0.8)]) == "yes"
    assert tables.verdict([e(0.6, 0.9), e(0.4, 0.8)]) == "not separated"  # one CI holds 0.5
    assert tables.verdict([e(0.6, 0.9), e(0.1, 0.45)]) == "no"  # a control beats the method
    assert tables.verdict([]) == "not separated"
    assert [p for _, p in tables.claims((("φ_DCN", "c"), ("φ_GCN", "c")))][2] == (("φ_DCN", "PPO"), ("φ_DCN", "c"))
    assert len(tables.claims()) == 2  # no control, no claim that the gain is the graph's


def test_an_undelayed_studys_second_claim_is_named_without_the_delay():
    run = lambda method, seed, final, delay: {**record("breakout", method, seed, final), "config": {"delay": delay}}
    for delay, name in ((1, "| breakout | 2. φ_DCN beats PPO | **yes**"), (20, "| breakout | 2. φ_DCN beats PPO under the delay | **yes**")):
        records = [run(m, s, (10.0 if m == "dcn" else 0.0) + s, delay) for m in ("none", "dcn") for s in range(5)]
        table = tables.claims_table(records)
        assert name in table, table
        assert ("under the delay" in table) == (delay > 1)


def test_the_reference_recipe_is_named_in_the_report():
    shaped = lambda method, mode, delta=0.6: {"method": method, "config": {"shaping": {"graph_mode": mode, "delta": delta}}}
    ppo = {"method": "none", "config": {"shaping": None}}
    note = tables.recipe_note([ppo, shaped("gcn", "episode"), shaped("dcn", "episode")])
    assert "φ_GCN-ref and φ_DCN-ref" in note and "α = 0.6)" in note and "our recipe" not in note
    assert "α = 0.6, 1)" in tables.recipe_note([shaped("dcn", "episode"), shaped("dcn", "episode", 1.0)])
    assert "our recipe" in tables.recipe_note([shaped("dcn", "episode"), shaped("dcn", "trajectory")])
    assert tables.recipe_note([ppo, shaped("dcn", "trajectory")]) == ""  # ours: no note
    assert tables.recipe_note([ppo]) == ""
    # Today's records keep δ beside the shaping, not in it; older ones (above) in it.
    today = {"method": "dcn", "config": {"delta": 1.0, "shaping": {"graph_mode": "episode"}}}
    assert "α = 0.6, 1)" in tables.recipe_note([shaped("dcn", "episode"), today])


def test_a_run_sits_beside_an_anchor_only_at_the_anchors_budget():
    from dcnjax.studies.published import Anchor

    anchors = {"breakout": Anchor(430.09, 8.12, 10_000_000, "CleanRL"), "pong": Anchor(20.7, None, 10_000_000, "paper")}
    run = lambda game, budget, score: {"env": game, "method": "none", "seed": 0, "budget": budget, "frames": 4 * budget,
                                       "final_return": score}
    table = tables.anchor_table([run("breakout", 10_000_000, 400.0), run("pong", 2_500_000, 3.0)], anchors, "theirs")
    lines = table.splitlines()
    assert lines[2] == "| breakout | PPO | 10,000,000 agent steps (40,000,000 frames) | 400.0 [400.0, 400.0] | 430.09 ± 8.12 | CleanRL |"
    assert lines[3] == ("| pong | PPO | 2,500,000 agent steps (10,000,000 frames) | 3.0 [3.0, 3.0] | none at this budget "
                        "(theirs: 20.7 at 10,000,000 agent steps) | paper |")
    assert tables.anchor_table([run("alien", 10, 1.0)], anchors, "x").splitlines()[2].endswith("| – | – |")
