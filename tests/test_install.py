"""The light install (issue 51, item 3): ``import dcnjax`` and the method's whole use (a graph of
transitions, the network fitted on it, F) import none of the packages of the extras, and each
part used without its extra stops with one line naming it.

Each check runs in a fresh interpreter, whose ``sys.modules`` is then read; a missing package is
simulated by a meta-path finder that refuses to find it (the packages are installed here).
"""

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The extras' packages (top-level modules) that the method must not import.
HEAVY = ("brax", "mujoco", "envpool", "ale_py", "orbax", "matplotlib", "tyro", "gymnasium", "stable_baselines3",
         "torch")

#: The method's public API used end to end: collect transitions into a graph, fit the network, shape.
METHOD_USE = """
import jax, jax.numpy as jnp, optax
import dcnjax
key = jax.random.key(0)
s = jax.random.normal(key, (64, 3))
s_next = s + 0.1
reward = (s[:, 0] > 0).astype(jnp.float32)
done = jnp.zeros(64, bool).at[31].set(True).at[63].set(True)
graph = dcnjax.create_graph(num_nodes=16, obs_dim=3, key=key)
graph = dcnjax.add_transitions(graph, s, s_next, reward, done)
params = dcnjax.init_params(jax.random.key(1), graph)
optimizer = optax.adam(1e-2)
operator, _ = dcnjax.graph_operator(graph)
params, _, loss = dcnjax.fit_network(params, optimizer.init(params), optimizer, graph, operator, steps=5)
F = dcnjax.shape(params, graph, s, s_next, gamma=0.99, terminated=done)
assert F.shape == (64,) and bool(jnp.isfinite(F).all()) and bool(jnp.isfinite(loss.total))
"""

#: Blocks the imports of the packages named in argv[1] (comma-separated), as if not installed.
BLOCKER = """
import importlib.abc, sys
BLOCKED = set(sys.argv[1].split(","))
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
        return None
sys.meta_path.insert(0, Blocker())
"""


def run(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def loaded_after(code: str) -> set[str]:
    """The HEAVY packages in ``sys.modules`` after a fresh interpreter runs ``code``."""
    out = run(code + f"\nimport json, sys\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))")
    assert out.returncode == 0, out.stderr[-3000:]
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.slow
def test_the_method_imports_no_package_of_the_extras():
    assert loaded_after("import dcnjax") == set()
    assert loaded_after(METHOD_USE) == set()
    assert loaded_after("import dcnjax.running_statistics, dcnjax.shaping, dcnjax.episode_graph") == set()


@pytest.mark.slow
def test_the_check_sees_the_parts_that_do_import_them():
    """The negative control: the MJX envs do load Brax and MuJoCo, the studies tyro and orbax."""
    assert {"brax", "mujoco"} <= loaded_after("import dcnjax.envs.mujoco")
    assert {"brax", "mujoco", "tyro", "orbax"} <= loaded_after("import dcnjax.studies.cli, dcnjax.studies.checkpoint")


#: (what is imported, the packages blocked, the extra the message must name)
PARTS = [
    ("import dcnjax.envs.mujoco", "brax", "mjx"),
    ("import dcnjax.envs.mujoco", "mujoco", "mjx"),
    ("import dcnjax.rl.trainer", "brax", "mjx"),
    ("from dcnjax.envs import native_mujoco; native_mujoco.envpool_module()", "envpool", "mujoco"),
    ("from dcnjax.envs import atari; atari.AtariVector('breakout', 1)", "ale_py", "atari"),
    ("from dcnjax.envs import atari; atari.games()", "ale_py", "atari"),
    ("import dcnjax.gymnasium", "gymnasium", "gymnasium"),
    ("import dcnjax.gymnasium.sb3", "stable_baselines3", "sb3"),
    ("import dcnjax.studies.mujoco", "tyro", "studies"),
    ("import dcnjax.studies.records", "orbax", "studies"),
]


@pytest.mark.slow
@pytest.mark.parametrize("code, blocked, extra", PARTS, ids=[f"{p[1]}-{p[0].split(';')[0]}" for p in PARTS])
def test_a_part_without_its_extra_stops_with_one_line_naming_it(code, blocked, extra):
    out = run(BLOCKER + code, blocked)
    assert out.returncode == 1, (out.stdout, out.stderr[-3000:])
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError: ") and f"needs dcnjax[{extra}] ({blocked} is not installed)" in last, last
    assert last.endswith(f"pip install 'dcnjax[{extra}]'") or f"pip install 'dcnjax[{extra}]'; " in last, last


@pytest.mark.slow
def test_the_studies_need_no_extra_of_another_env_family():
    """The main job's install (dcnjax[studies], which brings dcnjax[mjx]): the studies and the
    trainer import without EnvPool, Gymnasium, ale-py or SB3, the Atari presets included; the
    Atari study then stops at its flags with one line naming dcnjax[atari]."""
    blocked = "envpool,gymnasium,ale_py,stable_baselines3,torch"
    out = run(BLOCKER + "import dcnjax.studies.mujoco, dcnjax.studies.atari\nfrom dcnjax.rl import config\n"
                        "assert config.TrainConfig(env='breakout').env == 'breakout'", blocked)
    assert out.returncode == 0, out.stderr[-3000:]
    out = run(BLOCKER + "import runpy, sys\nsys.argv = ['atari.py', '--games', 'breakout']\n"
                        "runpy.run_path('experiments/atari.py', run_name='__main__')", blocked)
    assert out.returncode == 1 and out.stderr.strip().splitlines() == [
        "error: dcnjax.envs.atari (the Atari games) needs dcnjax[atari] (ale_py is not installed): "
        "pip install 'dcnjax[atari]'"], out.stderr[-3000:]


@pytest.mark.slow
def test_the_gymnasium_wrappers_shape_with_only_gymnasium_beside_the_method():
    """dcnjax[gymnasium] is enough: the wrappers shape through the method layer alone (dcnjax.shaper),
    so a fit runs with Brax, MuJoCo and the studies' packages blocked. Negative control: the trainer
    does need them."""
    code = BLOCKER + """
import gymnasium as gym
from dcnjax.gymnasium import DCNShaping, DelayedReward
env = DCNShaping(DelayedReward(gym.make("Pendulum-v1"), delay=5), fit_every=64)
env.reset(seed=0)
for _ in range(130):
    env.step(env.action_space.sample())
assert env.shaper.fits == 2, env.shaper.fits
"""
    blocked = "brax,mujoco,mujoco_mjx,envpool,ale_py,orbax,matplotlib,tyro"
    out = run(code, blocked)
    assert out.returncode == 0, out.stderr[-3000:]
    trainer = run(BLOCKER + "import dcnjax.rl.trainer", blocked)
    assert trainer.returncode != 0 and "dcnjax[mjx]" in trainer.stderr


def test_the_message_is_one_line_naming_the_extra():
    from dcnjax import extras

    assert extras.message("mjx", "dcnjax.envs.mujoco (the MJX envs)", "brax") == (
        "dcnjax.envs.mujoco (the MJX envs) needs dcnjax[mjx] (brax is not installed): pip install 'dcnjax[mjx]'")
    with pytest.raises(ImportError, match=r"needs dcnjax\[sb3\] \(no_such_package_xyz is not installed\)"):
        extras.require("sb3", "a part", "json", "no_such_package_xyz")
    extras.require("sb3", "a part", "json", "os.path")  # all there: nothing raised
    with pytest.raises(ValueError, match="unknown extra"):
        extras.message("nope", "a part", "x")


def test_every_extra_named_is_one_of_pyproject():
    import tomllib

    from dcnjax import extras

    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert set(extras.EXTRAS) <= set(declared)
    assert {"all", "test"} <= set(declared) and "dcnjax[all]" in declared["test"]
    named = {e for spec in declared["all"] for e in spec.partition("[")[2].rstrip("]").split(",")}
    assert named == set(declared) - {"all", "test"}


# ---- the README's example (issue 51: it runs as written, and loads none of the extras) --------------

README = Path(__file__).resolve().parents[1] / "README.md"


def example() -> str:
    """The README's ``python`` block (there is exactly one)."""
    blocks = re.findall(r"^```python\n(.*?)^```$", README.read_text(), flags=re.M | re.S)
    assert len(blocks) == 1, f"the README holds {len(blocks)} python blocks, not one"
    return blocks[0]


def test_the_readme_holds_one_example_of_the_shaper():
    code = example()
    assert "dcnjax.make_shaper(" in code and "dcnjax.Transitions(" in code and "+ step.F" in code
    assert code.rstrip().splitlines()[-1].startswith("assert ")


@pytest.mark.slow
def test_the_readme_example_runs_and_loads_no_package_of_the_extras():
    # The example's last line asserts F finite and every transition in G; loaded_after fails on
    # a non-zero exit, and gives the extras' packages left in sys.modules.
    code = example() + "\nassert 0 < float(step.stats['potential_return_spearman']) <= 1 and all(step.ok.values())\n"
    assert loaded_after(code) == set()
