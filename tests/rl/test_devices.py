"""Data-parallel training over several devices: the same global batch gives the same run.

Runs in a subprocess, because the CPU device count is fixed when JAX starts
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``).
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from jax.sharding import Mesh

from dcnjax.pagerank import PageRankOptions
from dcnjax.rl import devices, trainer
from dcnjax.rl.config import TrainConfig
from dcnjax.shaping import ShapingConfig

ROOT = Path(__file__).resolve().parents[2]

#: The program the 4-device process runs; ``FAST`` is set from conftest's ``fast_config`` (its repr).
PROGRAM = textwrap.dedent("""
    import dataclasses
    import jax, jax.numpy as jnp, numpy as np
    from dcnjax.pagerank import PageRankOptions
    from dcnjax.rl import devices, trainer
    from dcnjax.rl.config import TrainConfig
    from dcnjax.shaping import ShapingConfig

    inf = float("inf")  # a repr's unbounded clips
    FAST = {config}
    assert jax.device_count() == 4, jax.devices()
    for method in ("none", "dcn"):
        cfg = FAST.with_method(method)
        key = jax.random.PRNGKey(7)
        train_one = jax.jit(trainer.make_train(cfg))  # compiled once, run for two keys
        one_state, one = train_one(key)
        mesh = devices.env_mesh(4)
        many_state, many = jax.jit(trainer.make_train(cfg, mesh=mesh))(key)
        # The environments really are split over the four devices.
        obs = many_state.env_state.obs
        assert len(obs.sharding.device_set) == 4 and obs.sharding.shard_shape(obs.shape)[0] == cfg.num_envs // 4
        for a, b in zip(jax.tree.leaves(one_state.params), jax.tree.leaves(many_state.params)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
        for name in ("true_return", "env_steps", "policy_loss", "value_loss", "dcn_loss", "pagerank_iterations"):
            np.testing.assert_allclose(one[name], many[name], rtol=1e-4, atol=1e-5, err_msg=name)
        if method == "dcn":  # one shared graph: every device's transitions are counted once
            np.testing.assert_array_equal(one_state.shaping.graph.counts, many_state.shaping.graph.counts)
            assert float(many_state.shaping.graph.counts.sum()) == cfg.num_envs * cfg.unroll_length * (cfg.num_iterations - 1)
        # Seeds vmapped on top of the device split.
        keys = trainer.seed_keys([1, 2])
        vm = jax.jit(jax.vmap(trainer.make_train(cfg, mesh=mesh)))(keys)[1]
        solo = train_one(keys[1])[1]
        np.testing.assert_allclose(vm["policy_loss"][1], solo["policy_loss"], rtol=1e-4, atol=1e-5)
    try:
        trainer.make_trainer(dataclasses.replace(FAST, num_envs=6), mesh=mesh)
    except ValueError as e:
        assert "divisible" in str(e), e
    else:
        raise SystemExit("6 envs over 4 devices was not refused")
    print("ok")
""")


@pytest.mark.slow
def test_sharded_training_equals_one_device(fast_config):
    # The run's compiler flags (conftest.py) kept, four host devices added.
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip()
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    names = {"TrainConfig": TrainConfig, "ShapingConfig": ShapingConfig, "PageRankOptions": PageRankOptions,
             "inf": float("inf")}
    assert eval(repr(fast_config), names) == fast_config  # the program gets this very config
    program = PROGRAM.format(config=repr(fast_config))
    proc = subprocess.run([sys.executable, "-c", program], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-4000:]


def test_mesh_must_divide_the_environments(fast_config):
    mesh = Mesh(np.array(jax.devices()[:1] * 1), ("envs",))
    trainer.make_trainer(fast_config, mesh=mesh)  # 8 envs over 1 device: fine
    with pytest.raises(ValueError, match="devices"):
        devices.env_mesh(jax.device_count() + 1)
    with pytest.raises(ValueError, match="axis"):
        trainer.make_trainer(fast_config, mesh=Mesh(np.array(jax.devices()[:1]), ("batch",)))
