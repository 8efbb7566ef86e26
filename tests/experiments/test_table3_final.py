"""experiments/results/table3_v5/final_table.py, Table 3's final table: built from synthetic
parts in the study's layout, its verdicts checked on cases with known answers (a method above
every arm in every pair, identical arms as the negative control, a control beating the method),
an unfinished env listed as not run yet, and a recipe with no class-1 label flagged."""

import re
import sys
from pathlib import Path

import pytest

from dcnjax.rl import diagnostics
from dcnjax.studies import records as records_lib

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "experiments" / "results" / "table3_v5"))
import final_table  # noqa: E402

#: Each arm as the study's records hold it: (method, delay, the shaping's potential control,
#: GAE λ, the record's variant: a control or variant trained beside the methods).
ARMS = {"ppo": ("none", 20, None, 0.95, ""), "undelayed": ("none", 1, None, 0.95, ""),
        "gcn": ("gcn", 20, "none", 0.95, ""), "dcn": ("dcn", 20, "none", 0.95, ""),
        "constant": ("dcn", 20, "constant", 0.95, "shaping.potential_control=constant"),
        "lambda1": ("none", 20, None, 1.0, "gae_lambda=1.0")}
LOW, HIGH = [1.0, 2.0, 3.0, 4.0, 5.0], [101.0, 102.0, 103.0, 104.0, 105.0]
UNDELAYED, LAMBDA1 = [11.0, 12.0, 13.0, 14.0, 15.0], [6.0, 7.0, 8.0, 9.0, 10.0]
SAME = [10.0, 20.0, 30.0, 40.0, 50.0]


def run(env, arm, seed, final, class1=0.9):
    method, delay, control, gae_lambda, variant = ARMS[arm]
    shaping = None if control is None else {"operator": method, "potential_control": control}
    labels = {"class1_share": class1 if shaping else 0.0, "labelled_node_fraction": 0.05 if shaping else 0.0}
    return {"env": env, "method": method, "seed": seed, "final_return": final, "last100_return": final - 0.5,
            "diagnostics": {**dict.fromkeys(diagnostics.NAMES, 0.5), **labels},
            "config": {"env": env, "method": method, "delay": delay, "gae_lambda": gae_lambda, "shaping": shaping},
            **({"variant": variant} if variant else {})}


def write_part(root, name, runs):
    """A finished part's folder: its records and its table.md."""
    (root / name).mkdir()
    records_lib.append_records(root / name / "results.jsonl", runs)
    (root / name / "table.md").write_text("# a part\n")


def arms_runs(env, scores, **kw):
    return [run(env, arm, 100 + i, v, **kw) for arm, vs in scores.items() for i, v in enumerate(vs)]


@pytest.fixture
def root(tmp_path):
    """Walker2d-v5: φ_DCN above every arm in every pair. HalfCheetah-v5: every arm the same, and no
    class-1 label. Hopper-v5 in step 1's three folders: φ_DCN above φ_GCN and PPO, below the
    constant-Φ mix. Swimmer-v5 begun (records, no table.md): not finished. The others absent."""
    write_part(tmp_path, "walker2d_reference", arms_runs("Walker2d-v5", {
        "ppo": LOW, "undelayed": UNDELAYED, "gcn": LOW, "dcn": HIGH, "constant": LOW, "lambda1": LAMBDA1}))
    write_part(tmp_path, "halfcheetah_reference", arms_runs("HalfCheetah-v5", dict.fromkeys(ARMS, SAME), class1=0.0))
    hopper = arms_runs("Hopper-v5", {"ppo": LOW, "undelayed": UNDELAYED, "gcn": LOW, "dcn": HIGH})
    write_part(tmp_path, "hopper_reference_main", hopper)
    for name, arm, scores in (("hopper_reference_constant", "constant", [v + 100 for v in HIGH]),
                              ("hopper_reference_lambda1", "lambda1", LOW)):
        runs = [{k: v for k, v in run("Hopper-v5", arm, 100 + i, s).items() if k != "variant"}  # programs of their own
                for i, s in enumerate(scores)]
        write_part(tmp_path, name, runs)
    (tmp_path / "swimmer_reference").mkdir()
    records_lib.append_records(tmp_path / "swimmer_reference" / "results.jsonl", [run("Swimmer-v5", "ppo", 100, 1.0)])
    return tmp_path


def estimates(line):
    """Every ``value [low, high]`` of a table row, as floats."""
    return [tuple(map(float, m)) for m in re.findall(r"(\d\.\d\d) \[(\d\.\d\d), (\d\.\d\d)\]", line)]


def row(text, section, start):
    part = text[text.index(section):]
    return next(line for line in part.splitlines() if line.startswith(start))


def test_the_final_table_gives_each_claim_its_known_verdict(root):
    text = final_table.build(root)
    assert (root / "table3.png").read_bytes()[:4] == b"\x89PNG"
    assert (root / "table.md").read_text() == text
    claims = "Final return:"
    one = lambda name: f"**{name}**: 1.00 [1.00, 1.00]"
    assert row(text, claims, "| Walker2d-v5 |") == (
        f"| Walker2d-v5 | 5 | {one('yes')} | {one('yes')} | **yes**: vs PPO 1.00 [1.00, 1.00]; "
        "vs constant-Φ mix 1.00 [1.00, 1.00]; vs PPO λ = 1 1.00 [1.00, 1.00] |")
    # The negative control: identical arms are not separated (P = ½, its CI across it: the seeds resampled).
    cells = row(text, claims, "| HalfCheetah-v5 |").split(" | ")[2:]
    assert all(c.startswith("**not separated**: ") for c in cells)
    found = estimates(row(text, claims, "| HalfCheetah-v5 |"))
    assert len(found) == 5 and all(v == 0.5 and low < 0.5 < high for v, low, high in found)
    # A control above the method: the gain is not the graph's.
    assert row(text, claims, "| Hopper-v5 |").endswith(
        "| **no**: vs PPO 1.00 [1.00, 1.00]; vs constant-Φ mix 0.00 [0.00, 0.00]; vs PPO λ = 1 1.00 [1.00, 1.00] |")
    # Over the three finished envs (stratified): claim 1 (1 + ½ + 1) / 3, every resample above ½; claim 3's
    # constant (1 + ½ + 0) / 3: not separated.
    overall = row(text, claims, "| **all** (3 of 6 envs) |")
    first, *_, constant, _ = estimates(overall)
    assert overall.split(" | ")[2].startswith("**yes**: 0.83") and first[1] > 0.5
    assert overall.split(" | ")[4].startswith("**not separated**: ") and constant[0] == 0.5
    assert row(text, "Last 100 training episodes:", "| Walker2d-v5 |").startswith(f"| Walker2d-v5 | 5 | {one('yes')}")


def test_an_unfinished_env_is_listed_as_not_run_yet(root):
    text = final_table.build(root)
    for env in ("Swimmer-v5", "Ant-v5", "Humanoid-v5"):  # Swimmer's folder has records but no table.md
        assert row(text, "Final return:", f"| {env} |") == f"| {env} | – | not run yet | not run yet | not run yet |"
        assert row(text, "## Beside", f"| {env} |").split(" | ")[3] == "not run yet"
    assert "not run yet: Swimmer-v5, Ant-v5, Humanoid-v5" in text
    (root / "hopper_reference_lambda1" / "table.md").unlink()  # one of Hopper-v5's three parts unfinished
    text = final_table.build(root)
    assert row(text, "Final return:", "| Hopper-v5 |").startswith("| Hopper-v5 | – | not run yet |")
    assert "| **all** (2 of 6 envs) | 5/5 |" in text


def test_the_seed_delay_gap_and_labels_are_beside_ours(root):
    text = final_table.build(root)
    walker = row(text, "## Beside", "| Walker2d-v5 |")
    assert walker.startswith("| Walker2d-v5 | 2413.5 | 4620.9 | 3.0 [") and "| 103.0 [" in walker
    gap = row(text, "## The delay gap", "| Walker2d-v5 | final return |")
    assert gap.split(" | ")[2:4] == ["3.0", "13.0"] and gap.split(" | ")[-1].startswith("50% [")  # λ = 1: (8 − 3) / (13 − 3)
    cheetah = row(text, "## The labels", "| HalfCheetah-v5 | φ_DCN-ref |")
    assert "| 0.000 [0.000, 0.000] | 0.050 [0.050, 0.050] | **degenerate**" in cheetah
    assert row(text, "## The labels", "| Walker2d-v5 | φ_GCN-ref |").endswith("| – |")  # 0.9: nothing to flag


def test_a_finished_part_without_its_records_is_an_error_not_an_unrun_env(root):
    (root / "walker2d_reference" / "results.jsonl").unlink()
    with pytest.raises(SystemExit, match="table.md but no results.jsonl"):
        final_table.build(root)
