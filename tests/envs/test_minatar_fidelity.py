"""Our MinAtar (pgx's port) against MinAtar's numpy original, by the distributions of episode
return and length (dcnjax.studies.minatar_fidelity), at a CI's size: every game under a random
and a scripted policy (Seaquest's and Freeway's scripted only: their numpy episodes are the
slow ones) is not told apart from MinAtar, while MinAtar with one rule changed, or
with sticky actions off, is. The study of 2,000 episodes a side is
experiments/results/minatar_fidelity/."""

import pytest

pytest.importorskip("pgx")
pytest.importorskip("minatar")

from dcnjax.studies import minatar_fidelity as fidelity  # noqa: E402

#: A KS test's P below this tells two distributions apart (the study's threshold).
ALPHA = 1e-3
#: Episodes a side (Freeway's last 2,501 steps each, MinAtar's numpy steps them one by one).
EPISODES = {"freeway": 100}
DEFAULT_EPISODES = 300
KW = dict(max_steps=3000)


def episodes(game):
    return EPISODES.get(game, DEFAULT_EPISODES)


def told_apart(result) -> bool:
    return min(result["return_p"], result["length_p"]) < ALPHA


@pytest.mark.parametrize("game, policy", [(g, p) for g in ("asterix", "breakout", "space_invaders")
                                          for p in fidelity.POLICIES] + [("seaquest", "scripted"), ("freeway", "scripted")])
def test_our_games_are_not_told_apart_from_minatars(game, policy):
    n = episodes(game)
    # Each of our episodes starts from the no-op, as pgx's and a fresh MinAtar Environment's do;
    # a reused one carries its last action over (told apart on Space Invaders at 2,000 episodes).
    theirs = fidelity.play_minatar(game, policy, n, 1, carry_last_action=False, **KW)
    ours = fidelity.play_ours(game, policy, n, 0, **KW)
    result = fidelity.compare(ours, theirs)
    assert not told_apart(result), result
    if policy == "scripted":  # the scripted policy plays: longer episodes, more reward than chance
        random = fidelity.play_minatar(game, "random", n, 3, **KW)
        assert result["return_theirs"] > random["return"].mean() or result["length_theirs"] > random["length"].mean()


@pytest.mark.parametrize("control, game", [
    ("sticky_off", "breakout"), ("asterix_spawn_rate", "asterix"), ("seaquest_spawn_rate", "seaquest"),
    ("space_invaders_shot_interval", "space_invaders"), ("freeway_chicken_speed", "freeway"),
])
def test_minatar_with_one_rule_changed_is_told_apart(control, game):
    """The negative controls: the same test, the same sizes, tells MinAtar from itself with one
    thing changed (and the change is undone after)."""
    n = episodes(game)
    theirs = fidelity.play_minatar(game, "scripted", n, 1, **KW)
    changed = fidelity.play_control(control, game, "scripted", n, 2, **KW)
    assert told_apart(fidelity.compare(changed, theirs))
    again = fidelity.play_minatar(game, "scripted", n, 1, **KW)
    assert (again["return"] == theirs["return"]).all()  # the rule is MinAtar's again
    if control != "sticky_off":  # a rule of one game changes no other
        assert fidelity.play_control(control, "breakout", "scripted", 1, 0, **KW) is None
