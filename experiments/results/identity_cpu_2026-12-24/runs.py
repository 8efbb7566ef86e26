"""Issue 41's arms changed no run of an own program: every metric and parameter of six small runs
(2 seeds each), to compare two commits bit for bit on one machine.

    PYTHONPATH=<checkout> python experiments/results/identity_cpu_2026-12-24/runs.py OUT.npz   # at each commit
    python experiments/results/identity_cpu_2026-12-24/runs.py --compare BEFORE.npz AFTER.npz
"""

import sys

import jax
import numpy as np

from dcnjax.rl import trainer
from dcnjax.rl.config import replace
from dcnjax.shaping import reference_recipe
from tests.conftest import FAST

REFERENCE = replace(FAST, policy_distribution="gaussian", time_limit_as_termination=True, shaping=reference_recipe(),
                    activation="tanh")
CONFIGS = {
    "ppo": FAST.with_method("none"), "dcn": FAST, "constant": replace(FAST, shaping={"potential_control": "constant"}),
    "ppo_lambda1": replace(FAST, method="none", gae_lambda=1.0),
    "ref_dcn": REFERENCE, "ref_constant": replace(REFERENCE, shaping={"potential_control": "constant"}),
}


def record(path: str) -> None:
    out = {}
    for name, config in CONFIGS.items():
        state, metrics = jax.jit(jax.vmap(trainer.make_train(config)))(trainer.seed_keys([0, 1]))
        out.update({f"{name}/{k}": np.asarray(v) for k, v in metrics.items()})
        out.update({f"{name}/params{i}": np.asarray(leaf) for i, leaf in enumerate(jax.tree.leaves(state.params))})
    np.savez(path, **out)
    print(f"{len(out)} arrays to {path}")


def compare(before: str, after: str) -> None:
    a, b = np.load(before), np.load(after)
    assert set(a.files) == set(b.files), "different arrays"
    differ = [k for k in sorted(a.files) if not np.array_equal(a[k], b[k], equal_nan=True)]
    for k in differ:
        print(f"{k}: differs, at most {np.nanmax(np.abs(a[k] - b[k])):.3g} (largest |value| {np.nanmax(np.abs(a[k])):.3g})")
    print(f"{len(a.files)} arrays of {len(CONFIGS)} runs compared: {len(differ)} differ")


if __name__ == "__main__":
    compare(*sys.argv[2:4]) if sys.argv[1] == "--compare" else record(sys.argv[1])
