"""Command lines from the config tree (dcnjax.studies.cli.parse), in process: the preset as default,
flags over it, ``--help``, and the two kinds of refusal (ours: one line, exit status 1; tyro's:
its own message, exit status 2)."""

import dataclasses
import re
from typing import Annotated

import pytest

from dcnjax.rl.config import PRESETS, TrainConfig, replace
from dcnjax.studies import cli


@dataclasses.dataclass(frozen=True)
class Args:
    """A script's flags as dcnjax.studies.cli expects them."""

    seeds: int = 2
    """Seeds."""
    preset: str = "cpu"
    """Preset."""
    config: Annotated[TrainConfig, cli.FLAT] = PRESETS["cpu"]
    """The training configuration."""


def flat(text: str) -> str:
    """tyro's boxed message as one line: the box drawing gone, whitespace collapsed."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", text).split())


def test_without_flags_the_default_preset_is_the_config():
    args = cli.parse(Args, [])
    assert args == Args() and args.config == PRESETS["cpu"]


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_the_preset_flag_picks_the_default_config(name):
    args = cli.parse(Args, ["--preset", name])
    assert args.preset == name and args.config == PRESETS[name]


def test_flags_override_the_preset_in_any_order():
    flags = ["--num-envs", "32", "--delta", "0.25", "--shaping.pagerank.mu", "0.05",
             "--shaping.pagerank.solver", "solve", "--no-normalize-rewards", "--policy-hidden", "8", "8",
             "--shaped-critic", "--seeds", "3"]
    expected = replace(PRESETS["control"], num_envs=32, normalize_rewards=False, policy_hidden=(8, 8), delta=0.25,
                       shaped_critic=True, shaping={"pagerank": {"mu": 0.05, "solver": "solve"}})
    for argv in (["--preset", "control", *flags], [*flags, "--preset", "control"]):
        args = cli.parse(Args, argv)
        assert args.config == expected and args.seeds == 3 and args.preset == "control"
    # The preset's other settings stay (the control preset's corridor and centroid nodes).
    assert expected.env == "corridor" and expected.shaping.graph_assignment == "centroids"


def test_help_exits_zero_and_shows_the_presets_values(capsys):
    for preset, num_envs, graph_nodes in (("cpu", 24, 128), ("control", 16, 64)):
        with pytest.raises(SystemExit) as info:
            cli.parse(Args, ["--preset", preset, "--help"], description="A test script.")
        assert info.value.code == 0
        text = flat(capsys.readouterr().out)
        assert "A test script." in text
        for flag in ("--total-steps", "--learning-rate", "--delta", "--shaping.pagerank.mu",
                     "--shaping.pagerank.solver", "--seeds"):
            assert flag in text, flag
        assert re.search(rf"--num-envs INT Parallel environments\. \(default: {num_envs}\)", text), preset
        assert re.search(rf"--shaping\.graph-nodes INT .*?\(default: {graph_nodes}\)", text), preset
    assert "--env " not in text and "--shaping.operator" not in text  # set by the scripts' own flags


def refusal(argv) -> str:
    with pytest.raises(SystemExit) as info:
        cli.parse(Args, argv)
    message = info.value.code
    # A string code: Python prints it to stderr and exits with status 1.
    assert isinstance(message, str) and message.startswith("error: ") and "\n" not in message, message
    return message


def test_an_unknown_preset_is_one_line_naming_the_valid_ones():
    assert refusal(["--preset", "gpu"]) == "error: unknown preset 'gpu'; valid presets: brax, brax_halfcheetah, brax_ant, brax_humanoid, paper, reference, atari, atari_cpu, minatar, minatar_cpu, cpu, control"
    assert "unknown preset 'seed'" in refusal(["--preset", "seed", "--help"])  # before tyro sees --help


@pytest.mark.parametrize("argv, words", [
    (["--total-steps", "5"], "total_steps=5 is less than one iteration's batch"),
    (["--delay", "0"], "delay must be an integer >= 1, got 0"),
    (["--num-minibatches", "7"], "must be divisible by num_minibatches = 7"),
    (["--gamma", "0"], "gamma must lie in (0, 1]"),
    (["--learning-rate", "-1"], "learning_rate must be a positive number"),
    (["--delta", "-0.1"], "delta must lie in [0, 1]"),
    (["--dcn-every", "0"], "dcn_every must be an integer >= 1"),
])
def test_a_value_our_validation_refuses_is_one_line(argv, words):
    assert words in refusal(argv)


NESTED = [  # values the nested configs (ShapingConfig, PageRankOptions) refuse
    (["--shaping.pagerank.mu", "1.5"], "mu must lie in the open interval (0, 1), got 1.5"),
    (["--shaping.graph-nodes", "100"], "needs graph_nodes to be a power of two, got 100"),
]


@pytest.mark.parametrize("argv, words", NESTED)
def test_a_value_a_nested_config_refuses_is_one_line(argv, words):
    assert words in refusal(argv)


@pytest.mark.parametrize("argv, flag", [
    (["--gamma", "high"], "--gamma"),  # not a float
    (["--num-envs", "1.5"], "--num-envs"),  # not an int
    (["--momentum", "0.9"], "--momentum"),  # not a flag
    (["--shaping.pagerank.solver", "lu"], "--shaping.pagerank.solver"),  # not one of its choices
    (["--shaping.operator", "gcn"], "--shaping.operator"),  # suppressed: the scripts set the method
])
def test_tyros_own_parse_errors_keep_its_message_and_exit_status_2(capsys, argv, flag):
    with pytest.raises(SystemExit) as info:
        cli.parse(Args, argv)
    assert info.value.code == 2
    assert flag in flat(capsys.readouterr().err)


def test_a_flag_of_the_shaped_update_recorded_under_its_old_name_still_parses(capsys):
    """Before 2026-12-25 δ, A_Φ's form, the second critic and the fit period were ShapingConfig's
    (``--shaping.delta``); a recorded command line still runs, the same config, with a note."""
    old = ["--preset", "control", "--shaping.delta", "0.25", "--shaping.shaped_critic", "--shaping.dcn-every=3",
           "--shaping.eta", "5"]
    new = ["--preset", "control", "--delta", "0.25", "--shaped-critic", "--dcn-every=3", "--shaping.eta", "5"]
    assert cli.parse(Args, old).config == cli.parse(Args, new).config == replace(
        PRESETS["control"], delta=0.25, shaped_critic=True, dcn_every=3, shaping={"eta": 5.0})
    err = capsys.readouterr().err
    assert "note: --shaping.delta is now --delta" in err and "note: --shaping.dcn-every is now --dcn-every" in err
    assert "--shaping.eta" not in err  # a flag of the shaping's own is no renamed one
    assert cli.renamed_flags(["--shaping.deltas", "1"]) == ["--shaping.deltas", "1"]  # only whole names


def test_fail_is_an_exit_with_a_one_line_error():
    exit_ = cli.fail("no such thing")
    assert isinstance(exit_, SystemExit) and exit_.code == "error: no such thing"
