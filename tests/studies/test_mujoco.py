"""The delayed-reward study (dcnjax.studies.mujoco, run by experiments/mujoco_delayed.py): its flags,
its refusals before anything compiles, the output folder and --resume checks, its records;
and the script end to end at a reduced budget (slow)."""

import dataclasses
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dcnjax.rl import diagnostics, trainer
from dcnjax.rl.config import PRESETS, preset, replace
from dcnjax.studies import cli, mujoco as study, records as records_lib, tables

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "mujoco_delayed.py"


def flat(text: str) -> str:
    """tyro's boxed message as one line: the box drawing gone, whitespace collapsed."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", text).split())


# ---- the study's flags --------------------------------------------------------------------------

def test_run_config_and_identity():
    args = cli.parse(study.StudyArgs, ["--envs", "fast", "hopper", "--delta", "0.5", "--delay", "5",
                                       "--out", "/tmp/somewhere", "--no-progress", "--compile-workers", "2"])
    for method in ("none", "gcn", "dcn"):
        cfg = args.run_config("hopper", method)
        assert cfg.env == "hopper" and cfg.method == method and cfg.delay == 5
        assert cfg == replace(PRESETS["cpu"], env="hopper", delay=5, delta=0.5, method=method)
    identity = args.identity()
    # What a resume must repeat: the study's flags and the whole config, nested, as JSON.
    assert set(identity) == {"envs", "methods", "seeds", "seed_start", "undelayed_ppo", "constant_phi", "ppo_gae_lambdas",
                             "share_programs", "preset", "checkpoint_every", "config"}
    assert identity["envs"] == ["fast", "hopper"] and identity["config"]["delay"] == 5
    assert identity["config"]["delta"] == 0.5 and identity["config"]["shaping"]["pagerank"]["mu"] == 0.01
    assert json.loads(json.dumps(identity)) == identity
    # Where the output goes and how it is shown is not part of it.
    same = cli.parse(study.StudyArgs, ["--envs", "fast", "hopper", "--delta", "0.5", "--delay", "5"])
    assert same.identity() == identity and same != args


def test_runs_and_their_programs():
    """The study's runs (an undelayed PPO after each env's methods) and how they group into
    programs: one per (env, method) by default, one per env with --share-programs."""
    args = cli.parse(study.StudyArgs, ["--envs", "fast", "hopper", "--undelayed-ppo"])
    configs = study.check_flags(args)
    assert list(configs) == [(e, m, d, "") for e in ("fast", "hopper")
                             for m, d in (("none", 20), ("gcn", 20), ("dcn", 20), ("none", 1))]
    assert configs[("hopper", "none", 1, "")] == replace(args.run_config("hopper", "none"), delay=1)
    assert study.programs_of(args, configs) == [[key] for key in configs]
    shared = study.programs_of(cli.parse(study.StudyArgs, ["--envs", "fast", "hopper", "--undelayed-ppo", "--share-programs"]),
                               configs)
    assert shared == [list(configs)[:4], list(configs)[4:]]
    assert [study.program_name(keys, 20) for keys in shared] == ["fast-none+gcn+dcn+none_delay1",
                                                                "hopper-none+gcn+dcn+none_delay1"]
    assert study.run_label(("hopper", "none", 1), 20) == "hopper/PPO · delay=1"
    with pytest.raises(SystemExit):  # --undelayed-ppo at --delay 1 would train the same run twice
        study.check_flags(cli.parse(study.StudyArgs, ["--undelayed-ppo", "--delay", "1"]))


def test_minatars_games_are_envs_of_this_study():
    """The MinAtar study of the GPU queue (issue 52): its games' runs and their one shared program."""
    argv = ["--preset", "minatar", "--envs", "minatar-breakout", "--methods", "none", "gcn", "dcn", "--constant-phi", "dcn",
            "--share-programs"]
    args = cli.parse(study.StudyArgs, argv)
    configs = study.check_flags(args)
    assert [k[1] for k in configs] == ["none", "gcn", "dcn", "dcn"] and len(study.programs_of(args, configs)) == 1
    assert configs[("minatar-breakout", "dcn", 1, "")].shaping.graph_features == "flattened"
    with pytest.raises(SystemExit, match="or MinAtar's minatar-asterix"):
        study.check_flags(cli.parse(study.StudyArgs, ["--envs", "minatar-pong"]))
    # its tables say which family they are of; a MuJoCo study's, or a mixed one's, keep their title
    assert study.study_name(["minatar-breakout", "minatar-seaquest"]) == "MinAtar"
    assert study.study_name(["hopper"]) == study.study_name(["hopper", "minatar-breakout"]) == "Delayed-reward MuJoCo"


def test_controls_and_variants_trained_beside_the_methods():
    """--constant-phi and --ppo-gae-lambdas: the runs they add after an env's methods, their
    configs, names and labels, and (with --share-programs) the one program they share."""
    argv = ["--envs", "fast", "--undelayed-ppo", "--constant-phi", "dcn", "--ppo-gae-lambdas", "1.0"]
    args = cli.parse(study.StudyArgs, argv)
    configs = study.check_flags(args)
    constant, lambda1 = ("fast", "dcn", 20, study.CONSTANT_PHI), ("fast", "none", 20, "gae_lambda=1.0")
    assert list(configs)[4:] == [constant, lambda1]
    assert configs[constant] == replace(args.run_config("fast", "dcn"), shaping={"potential_control": "constant"})
    assert configs[lambda1] == replace(args.run_config("fast", "none"), gae_lambda=1.0)
    assert study.run_label(constant, 20) == "fast/φ_DCN · shaping.potential_control=constant"
    assert study.run_label(lambda1, 20) == "fast/PPO · gae_lambda=1.0"
    # The labels are those the tables give the runs (dcnjax.studies.tables.label_arms).
    records = [{"env": "fast", "method": k[1], "config": dataclasses.asdict(c)} for k, c in configs.items()]
    assert [tables.arm(r) for r in tables.label_arms(records[4:], reference=records[:4])] == [
        "φ_DCN · shaping.potential_control=constant", "PPO · gae_lambda=1.0"]
    shared = study.programs_of(cli.parse(study.StudyArgs, [*argv, "--share-programs"]), configs)
    assert shared == [list(configs)]
    assert study.program_name(shared[0], 20) == "fast-none+gcn+dcn+none_delay1+dcn_constant+none_gae_lambda1.0"
    assert study.variant_of(("fast", "none", 20)) == "" and study.variant_of(lambda1) == "gae_lambda=1.0"
    # A study without them keeps its runs' keys, and so its programs' names (its checkpoints).
    plain = cli.parse(study.StudyArgs, ["--envs", "fast", "--undelayed-ppo", "--share-programs"])
    assert study.program_name(study.programs_of(plain, study.check_flags(plain))[0], 20) == "fast-none+gcn+dcn+none_delay1"


def test_run_records_hold_the_nested_config_and_each_seeds_curves(fast_config):
    n = fast_config.num_iterations
    metrics = {name: np.zeros((2, n)) for name in trainer.METRIC_NAMES}
    metrics["true_return"] = np.array([np.arange(n), 10 + np.arange(n)], float)
    metrics["true_return_sum"], metrics["episodes"] = 2.0 * metrics["true_return"], np.full((2, n), 2.0)
    metrics["env_steps"] = np.broadcast_to(fast_config.batch_size * np.arange(1, n + 1), (2, n))
    # Evaluations after updates 2, 4 and 5 (iterations 2, 4, 5), NaN between.
    metrics["eval_return"] = np.full((2, n), np.nan)
    metrics["eval_return"][:, [2, 4, 5]] = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    metrics["eval_return_std"] = np.where(np.isnan(metrics["eval_return"]), np.nan, 0.5)
    timing, info = {"run_s": 1.0}, {"device": "cpu:", "command": "python x.py"}
    for cfg in (replace(fast_config, eval_every=2), replace(fast_config, eval_every=2, method="none")):
        records = study.run_records(cfg, [100, 101], metrics, timing, info)
        assert [(r["env"], r["method"], r["seed"], r["budget"]) for r in records] == [
            ("fast", cfg.method, 100, cfg.total_steps), ("fast", cfg.method, 101, cfg.total_steps)]
        assert "variant" not in records[0]  # the study's methods: no variant
        variant = study.run_records(cfg, [100], metrics, timing, info, "gae_lambda=1.0")[0]
        assert variant["variant"] == "gae_lambda=1.0" and records_lib.run_key(variant)[3] == "gae_lambda=1.0"
        assert records_lib.split_variants(records + [variant]) == (records, [variant])
        assert [r["final_return"] for r in records] == [3.0, 6.0]  # the last evaluation
        assert records[1]["eval_returns"] == [4.0, 5.0, 6.0] and records[1]["eval_returns_std"] == [0.5] * 3
        assert records[0]["eval_env_steps"] == [fast_config.batch_size * k for k in (3, 5, 6)]
        assert [r["final_train_return"] for r in records] == [n - 1, 10 + n - 1]  # the last iteration's episodes
        assert list(records[1]["true_returns"]) == list(10 + np.arange(n))
        assert "eval_return" not in records[0]["metrics"]
        assert set(records[0]["diagnostics"]) == set(diagnostics.NAMES)
        assert "true_return" not in records[0]["metrics"] and "dcn_loss" in records[0]["metrics"]
        assert records[0]["timing"] == timing and records[0]["device"] == "cpu:"
        shaping = records[0]["config"]["shaping"]
        if cfg.method == "none":
            assert shaping is None
        else:
            assert shaping["operator"] == "dcn" and shaping["pagerank"]["mu"] == 0.01 and shaping["graph_nodes"] == 16


def test_progress_tracks_the_last_finite_return_and_the_wall_time():
    progress = study.Progress(iterations=3, seeds=2, batch_size=10, label="fast/φ_DCN", enabled=False)
    progress.open()
    shaping = {name: 0.5 for name in study.PROGRESS_DIAGNOSTICS}
    for iteration, ret, evaluated in ((0, np.nan, np.nan), (1, 3.0, 7.0), (0, np.nan, np.nan), (2, 4.0, np.nan)):
        progress({"iteration": iteration, "true_return": ret, "eval_return": evaluated, **shaping})
    progress.close()
    assert progress.returns == {1: 3.0, 2: 4.0} and progress.steps == 40
    assert progress.evaluations == {1: 7.0}
    assert set(progress.wall_time) == {0, 1, 2} and progress.wall_time[2] >= progress.wall_time[0] >= 0
    assert progress.shaping == shaping


# ---- refused with one line, before anything compiles ---------------------------------------------

@pytest.fixture
def tripwire(monkeypatch):
    """Compilation replaced by a tripwire: a test that reaches it has passed every check."""
    def compile_all(*args, **kwargs):
        raise AssertionError("compiled despite bad input")

    monkeypatch.setattr(study.compilation, "compile_all", compile_all)


def run_study(argv):
    return study.main(cli.parse(study.StudyArgs, [str(a) for a in argv]))


def refused(argv, capsys) -> str:
    """The one-line message a study refuses ``argv`` with (exit status 1)."""
    with pytest.raises(SystemExit) as info:
        run_study(argv)
    message = info.value.code
    assert isinstance(message, str) and message.startswith("error: ") and "\n" not in message, (message, capsys.readouterr().err)
    return message


OURS, TYRO = "ours", "tyro"


@pytest.mark.parametrize("argv, words, kind", [
    (["--envs", "pong"], "unknown environment 'pong'", OURS),
    (["--methods", "ddpg"], "--methods", TYRO),  # not one of its choices
    (["--total-steps", "0"], "total_steps must be", OURS),
    (["--num-envs", "-4"], "num_envs must be", OURS),
    (["--seeds", "0"], "--seeds must be >= 1", OURS),
    (["--checkpoint-every", "0"], "--checkpoint-every must be >= 1", OURS),
    (["--compile-workers", "0"], "--compile-workers must be >= 1", OURS),
    (["--stop-after-s", "0"], "--stop-after-s must be > 0", OURS),
    (["--preset", "gpu"], "unknown preset 'gpu'", OURS),
    (["--seed-start", "-1"], "--seed-start must be >= 0", OURS),
    (["--envs"], "--envs needs at least one value", OURS),
    (["--methods", "dcn", "dcn"], "--methods lists a value twice", OURS),
    (["--methods", "none", "gcn", "--constant-phi", "dcn"], "--constant-phi dcn: the constant-Φ control is of a shaping "
     "method of --methods (gcn)", OURS),
    (["--constant-phi", "none"], "--constant-phi none", OURS),
    (["--constant-phi", "dcn", "dcn"], "--constant-phi lists a value twice", OURS),
    (["--ppo-gae-lambdas", "0"], "--ppo-gae-lambdas 0: a GAE λ is in (0, 1]", OURS),
    (["--ppo-gae-lambdas", "0.95"], "is the study's own --gae-lambda", OURS),
    (["--delay", "0"], "delay must be an integer >= 1", OURS),
    (["--episode-length", "0"], "episode_length must be an integer >= 1", OURS),
    (["--num-minibatches", "7"], "must be divisible by num_minibatches = 7", OURS),
    (["--total-steps", "5"], "total_steps=5 is less than one iteration's batch", OURS),
    (["--gamma", "0"], "gamma must lie in (0, 1]", OURS),
    (["--shaping.pagerank.mu", "1.5"], "mu must lie in the open interval (0, 1)", OURS),
    (["--delta", "-0.1"], "delta must lie in [0, 1]", OURS),
    (["--methods", "none", "--shaping.graph-nodes", "100"], "power of two", OURS),  # checked for PPO too
    (["--gamma", "high"], "--gamma", TYRO),  # not a float
    (["--momentum", "0.9"], "--momentum", TYRO),  # not a flag
    (["--shaping.pagerank.solver", "lu"], "--shaping.pagerank.solver", TYRO),  # not one of its choices
])
def test_bad_flags_are_refused_before_compiling(tripwire, tmp_path, capsys, argv, words, kind):
    """Ours (the nested configs' refusals included): one line, exit status 1. tyro's parse
    errors: its message, status 2."""
    with pytest.raises(SystemExit) as info:
        run_study([*argv, "--out", tmp_path / "out"])
    code = info.value.code
    if kind == OURS:
        assert isinstance(code, str) and code.startswith("error: ") and "\n" not in code, code
        assert words in code
    else:
        assert code == 2
        assert words in flat(capsys.readouterr().err)
    assert not (tmp_path / "out").exists()


def test_unwritable_output_folder_is_refused(tripwire, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert "cannot write to --out" in refused(["--out", blocker / "study"], capsys)


def test_resume_checks_the_folder_and_the_flags(tripwire, tmp_path, capsys):
    out = tmp_path / "study"
    flags = ["--out", out, "--envs", "fast"]
    assert "holds no study" in refused([*flags, "--resume"], capsys)
    with pytest.raises(AssertionError, match="compiled despite"):  # valid: writes study.json, then the tripwire
        run_study([*flags, "--delay", "20"])
    saved = json.loads((out / "study.json").read_text())
    assert saved["flags"]["config"]["delay"] == 20 and saved["seeds"] == [100, 101, 102, 103]
    assert "different flags (config.delay)" in refused([*flags, "--delay", "10", "--resume"], capsys)
    assert "different flags (config.shaping.pagerank.mu)" in refused(
        [*flags, "--shaping.pagerank.mu", "0.05", "--resume"], capsys)
    assert "different flags (seeds)" in refused([*flags, "--seeds", "2", "--resume"], capsys)
    assert "already holds a study" in refused(flags, capsys)
    with pytest.raises(AssertionError, match="compiled despite"):  # the same flags resume (and would compile)
        run_study([*flags, "--delay", "20", "--resume", "--no-progress"])


def test_a_refused_resume_names_the_config_flag_that_differs(tripwire, tmp_path, capsys):
    out = tmp_path / "study"
    with pytest.raises(AssertionError, match="compiled despite"):
        run_study(["--out", out, "--envs", "fast"])
    message = refused(["--out", out, "--envs", "fast", "--delay", "10", "--resume"], capsys)
    assert "different flags (config.delay)" in message, message


# ---- the script end to end ---------------------------------------------------------------------

BATCHES = 8
BUDGET = BATCHES * preset("cpu").batch_size  # the default preset's batch, eight times


def run_cli(*args, timeout=900):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.mark.slow
def test_default_run_at_reduced_budget_writes_results_table_and_curves(tmp_path):
    out = tmp_path / "study"
    proc = run_cli("--total-steps", str(BUDGET), "--seeds", "2", "--undelayed-ppo", "--share-programs", "--out", str(out),
                   "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    head = shutil.which("git") and subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert sorted((r["env"], r["method"], r["config"]["delay"], r["seed"]) for r in records) == sorted(
        [("hopper", m, 20, s) for m in ("none", "gcn", "dcn") for s in (100, 101)] + [("hopper", "none", 1, 100), ("hopper", "none", 1, 101)]
    )
    for r in records:
        assert r["budget"] == BUDGET and r["env_steps"][-1] == BUDGET
        assert len(r["true_returns"]) == len(r["env_steps"]) == BATCHES  # the first a warm-up
        assert r["final_return"] == pytest.approx(r["final_return"])  # finite
        if r["method"] == "none":
            assert r["config"]["shaping"] is None
        else:
            assert r["config"]["shaping"]["operator"] == r["method"]
        assert r["config"]["total_steps"] == BUDGET
        assert r["timing"]["compile_s"] > 0 and r["timing"]["steps_per_s"] > 0
        # All four runs (8 with their seeds) trained side by side in one program (dcnjax.rl.arms).
        assert r["timing"]["program"] == "hopper-none+gcn+dcn+none_delay1" and r["timing"]["program_runs"] == 8
        assert r["versions"]["jax"] and r["device"].startswith("cpu")
        assert not head or r["commit"].split("+")[0] == head  # the source that produced the record
        assert 0 < r["timing"]["program_bytes"] < 2**30
        assert "mujoco_delayed.py" in r["command"]
    table = (out / "table.md").read_text()
    for word in ("hopper", "PPO mean", "φ_GCN IQM", "φ_DCN mean", "PPO · delay=1 mean", f"{BUDGET:,}"):
        assert word in table
    assert table.count("[") >= 8  # a CI for each cell
    assert "φ_DCN theirs" in table  # the seed's Table 3 beside ours
    recovered = table[table.index("## The delay gap recovered"):table.index("## Area under")]
    assert [line.split(" | ")[1] for line in recovered.splitlines() if line.startswith("| hopper |")] == ["φ_GCN", "φ_DCN"]
    # The shaping diagnostics: in every record, and a table of them (shaping methods only).
    for r in records:
        assert set(r["diagnostics"]) == set(diagnostics.NAMES)
        assert set(diagnostics.NAMES) <= set(r["metrics"])
    shaping = table[table.index("## Shaping diagnostics"):]
    diagnostic_rows = [line for line in shaping.splitlines() if line.startswith("| hopper | φ_")]
    assert len(diagnostic_rows) == 2 and "| hopper | PPO |" not in shaping
    assert "shaping_to_reward_std" in table and "potential_return_spearman" in table
    printed = [line for line in proc.stdout.splitlines() if line.startswith("| hopper |")]
    assert len(printed) == 3 and sum(line.startswith("| hopper | φ_") for line in printed) == 2  # both tables
    assert (out / "diagnostics.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    png = (out / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000

    # Rerunning into the same folder is refused, and nothing is overwritten.
    before = (out / "results.jsonl").read_bytes()
    again = run_cli("--total-steps", str(BUDGET), "--seeds", "1", "--out", str(out))
    assert again.returncode == 1 and "already holds a study" in again.stderr
    assert (out / "results.jsonl").read_bytes() == before


@pytest.mark.slow
@pytest.mark.parametrize("args, message, status", [
    (["--envs", "pong"], "unknown environment 'pong'", 1),
    (["--total-steps", "10"], "less than one iteration", 1),
    (["--seeds", "0"], "--seeds must be >= 1", 1),
    (["--preset", "gpu"], "unknown preset", 1),
    (["--gamma", "high"], "--gamma", 2),  # tyro's own parse error
])
def test_bad_flags_fail_fast_with_one_line(tmp_path, args, message, status):
    proc = run_cli(*args, "--out", str(tmp_path / "x"), timeout=120)
    assert proc.returncode == status, proc.stderr[-2000:]
    if status == 1:  # ours: the last line, whole
        assert proc.stderr.strip().splitlines()[-1].startswith("error: ") and message in proc.stderr.strip().splitlines()[-1]
    else:
        assert message in flat(proc.stderr)
    assert not (tmp_path / "x").exists()


def test_a_study_written_with_the_shaped_update_in_its_shaping_resumes(tmp_path):
    """Before 2026-12-25 a study.json kept δ, A_Φ's form, the second critic and the fit period
    in ``config.shaping`` (``shaping.delta``); it resumes as the same flags, and one of them
    changed is still refused under its new name."""
    args = cli.parse(study.StudyArgs, ["--out", str(tmp_path), "--envs", "fast", "--delta", "0.5", "--dcn-every", "2"])
    seeds = [100, 101]
    study.prepare_out(args, seeds)
    saved = json.loads((tmp_path / "study.json").read_text())
    config = saved["flags"]["config"]
    for name in ("delta", "shaped_advantage", "shaped_critic", "dcn_every"):
        config["shaping"][name] = config.pop(name)  # the layout of before
    (tmp_path / "study.json").write_text(json.dumps(saved))
    resumed = dataclasses.replace(args, resume=True)
    assert study.prepare_out(resumed, seeds) == tmp_path
    assert study.load_args(tmp_path)[0].config == args.config
    other = dataclasses.replace(resumed, config=dataclasses.replace(args.config, delta=0.9))
    with pytest.raises(SystemExit, match=r"different flags \(config.delta\)"):
        study.prepare_out(other, seeds)
    # A study recorded in that layout reads back (table3_v5's reference arms: A_comb at α = 0.6).
    recorded = ROOT / "experiments" / "results" / "table3_v5" / "walker2d_reference"
    assert '"delta"' in (recorded / "study.json").read_text()
    loaded, _ = study.load_args(recorded)
    assert (loaded.config.delta, loaded.config.shaped_advantage) == (0.6, "monte_carlo")
    assert "delta" not in dataclasses.asdict(loaded.config.shaping)


def test_a_study_written_before_a_config_field_existed_resumes_with_the_field_at_its_default(tmp_path):
    args = cli.parse(study.StudyArgs, ["--out", str(tmp_path), "--envs", "fast"])
    seeds = [100, 101, 102, 103]
    study.prepare_out(args, seeds)
    saved = json.loads((tmp_path / "study.json").read_text())
    del saved["flags"]["config"]["adam_eps"]  # as a study written before the field existed
    del saved["flags"]["constant_phi"], saved["flags"]["ppo_gae_lambdas"]  # and before these flags did
    (tmp_path / "study.json").write_text(json.dumps(saved))
    resumed = dataclasses.replace(args, resume=True)
    assert study.prepare_out(resumed, seeds) == tmp_path  # its default is what the older code did
    with pytest.raises(SystemExit, match=r"different flags \(constant_phi\)"):
        study.prepare_out(dataclasses.replace(resumed, constant_phi=("dcn",)), seeds)
    other = dataclasses.replace(resumed, config=dataclasses.replace(args.config, adam_eps=1e-5))
    with pytest.raises(SystemExit, match=r"different flags \(config.adam_eps\)"):
        study.prepare_out(other, seeds)
    with pytest.raises(SystemExit, match=r"different flags \(seeds\)"):
        study.prepare_out(resumed, seeds[:2])
    # A study recorded before the optimiser's fields existed reads back (evaluate_gymnasium.py's path).
    recorded = ROOT / "experiments" / "results" / "gymnasium_hopper_cpu"
    assert "adam_eps" not in (recorded / "study.json").read_text()
    loaded, loaded_seeds = study.load_args(recorded)
    assert loaded.config.adam_eps == 1e-8 and loaded_seeds == [100, 101, 102, 103]
