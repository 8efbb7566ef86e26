"""dcnjax.running_statistics against Brax's: the same lowered programs, the same pytree, states
that pass between the two (the Gymnasium wrappers use ours; the trainer Brax's)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcnjax import running_statistics as ours

brax_rs = pytest.importorskip("brax.training.acme.running_statistics")
brax_specs = pytest.importorskip("brax.training.acme.specs")

D = 5


def states():
    return ours.init_state(ours.Array((D,), jnp.float32)), brax_rs.init_state(brax_specs.Array((D,), jnp.float32))


def text(f, *args) -> str:
    return jax.jit(f).lower(*args).as_text(debug_info=False)


@pytest.mark.parametrize("case", ["plain", "weights", "std_min", "3d"])
def test_update_lowers_to_brax_program(case):
    """The trainer's and the wrappers' calls: rows (T, E, d) or (N, d), weighted or not, a std floor."""
    shape = (4, 3, D) if case == "3d" else (7, D)
    batch = jax.random.normal(jax.random.key(0), shape)
    weights = (jnp.arange(7) % 2).astype(jnp.float32) if case == "weights" else None
    kw = {"std_min_value": 1e-2} if case == "std_min" else {}

    def step(module):
        return lambda state, x, w: module.update(state, x, weights=w, **kw)

    mine, brax = states()
    assert text(step(ours), mine, batch, weights) == text(step(brax_rs), brax, batch, weights)
    new_mine, new_brax = jax.jit(step(ours))(mine, batch, weights), jax.jit(step(brax_rs))(brax, batch, weights)
    for a, b in zip(jax.tree.leaves(new_mine), jax.tree.leaves(new_brax)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(new_mine.count) == int(new_brax.count.to_numpy()) == (
        int(weights.sum()) if case == "weights" else int(np.prod(shape[:-1])))


def test_normalize_and_init_lower_to_brax_programs():
    mine, brax = states()
    batch = jax.random.normal(jax.random.key(1), (6, D)) * 3
    mine, brax = ours.update(mine, batch), brax_rs.update(brax, batch)
    for clip in (None, 10.0):
        assert (text(lambda s, x: ours.normalize(x, s, max_abs_value=clip), mine, batch)
                == text(lambda s, x: brax_rs.normalize(x, s, max_abs_value=clip), brax, batch))
    assert (jax.jit(lambda: ours.init_state(ours.Array((D,), jnp.float32))).lower().as_text(debug_info=False)
            == jax.jit(lambda: brax_rs.init_state(brax_specs.Array((D,), jnp.float32))).lower().as_text(debug_info=False))


def test_the_states_are_the_same_tree_and_pass_between_the_two():
    """Same leaves under the same key paths (a checkpoint of one restores into the other), and a
    count carried past 2³² the same way (the 64-bit count's carry)."""
    mine, brax = states()
    paths = lambda state: [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(state)[0]]
    assert paths(mine) == paths(brax) == [".mean", ".std", ".count.hi", ".count.lo", ".summed_variance", ".std_eps"]
    batch = jnp.ones((3, D))
    np.testing.assert_array_equal(brax_rs.update(jax.tree.unflatten(jax.tree.structure(brax), jax.tree.leaves(mine)),
                                                 batch).mean, ours.update(mine, batch).mean)
    big = ours.UInt64(hi=0, lo=2**32 - 2) + jnp.int32(5)
    assert (int(big.hi), int(big.lo), int(big)) == (1, 3, 2**32 + 3)
    with pytest.raises(ValueError):
        ours.update(mine, jnp.ones((3, D + 1)))
