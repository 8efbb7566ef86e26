"""Shared fixtures: small graphs of the families the PageRank tests sweep, a float64 switch,
the small training config the trainer tests run (``fast_config``), environments with a NaN
injected at a known step (``fast_env``) and a tiny env with known rewards (``toy_env``).

Test modules take these as fixtures; none imports another test module.
"""

import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State, Wrapper

# The repository root, so that tests import the benchmarks' helpers as ``benchmarks.<name>``
# however pytest is started (``python -m pytest`` puts the working directory on the path,
# ``pytest`` does not).
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from dcnjax.envs import mujoco as envs  # noqa: E402  (after the path: this checkout's dcnjax, however pytest starts)
from dcnjax.rl.config import TrainConfig  # noqa: E402
from dcnjax.shaping import ShapingConfig  # noqa: E402


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: runs a script or a Python program in a subprocess (its own start-up and "
        "compiles: seconds to minutes on CPU); part of the default run, deselect with -m 'not slow'",
    )
    compile_cheaply()
    share_compilation_cache()


#: XLA's CPU compiler as the test run sets it (unless ``XLA_FLAGS`` is set): LLVM at -O0, and
#: XLA's loop emitters in place of its fusion emitters. Compiling is most of what a test costs on
#: CPU (the suite's programs are small and run briefly), and these flags make it cheaper: see
#: :func:`compile_cheaply`.
TEST_XLA_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"


def compile_cheaply() -> None:
    """Set :data:`TEST_XLA_FLAGS` for the run, where ``XLA_FLAGS`` is not set already.

    Measured on this project's 2-core CPU (``benchmarks/compile_flags.py``, 2026-12-24, CPU
    seconds, jax 0.10.2): the ``fast_config``-sized φ_DCN trainer compiles in 11.3 s against 27.1
    at XLA's defaults, and PPO on MJX's inverted pendulum (the ``cpu`` preset) in 45.0 against
    105.4, while its 20,480 env steps run in 5.1 s against 1.7: on that task the flags pay while a
    program runs fewer than ≈ 360,000 env steps after compiling (the test that PPO learns it runs
    2 × 100,352). Neither flag enables fast math: the arithmetic is IEEE either way, though not
    always in the same order, and a test compares only what one run computes under the same
    flags (the workers and subprocesses inherit them). A jaxlib that no
    longer knows a flag aborts at start-up, so the flags are first tried in a child process, and
    left unset (XLA's defaults) where it fails. Set ``XLA_FLAGS`` (empty for the defaults) to choose."""
    if "XLA_FLAGS" in os.environ:
        return
    probe = subprocess.run([sys.executable, "-c", "import jax; jax.jit(lambda x: x + 1)(1.0).block_until_ready()"],
                           env={**os.environ, "XLA_FLAGS": TEST_XLA_FLAGS, "JAX_PLATFORMS": "cpu"},
                           capture_output=True, timeout=300)
    if probe.returncode == 0:
        os.environ["XLA_FLAGS"] = TEST_XLA_FLAGS


#: Set when this process made the run's compilation cache (and so removes it at the end).
_OWN_CACHE: list[str] = []


def share_compilation_cache() -> None:
    """One JAX persistent compilation cache for the whole test run, new and empty at its start.

    Many tests compile the same programs (the ``fast_config`` trainer, a study's program in the
    process that trains it and in the one that resumes it, a script's subprocess after the test
    that built its config), and compiling is most of what they cost on CPU. The first process to
    configure (xdist's controller, or a plain ``pytest``) makes a fresh folder and names it in
    ``JAX_COMPILATION_CACHE_DIR``, which the workers and every subprocess a test starts inherit,
    so each distinct program is compiled once per run, never taken from an earlier one. A cache
    entry is the compiled executable itself: a hit runs the same code (programs with host
    callbacks are never cached by JAX). A ``JAX_COMPILATION_CACHE_DIR`` set before the run is
    used as it is (set it to an empty string for no cache)."""
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="dcnjax-test-jax-cache-")
        _OWN_CACHE.append(os.environ["JAX_COMPILATION_CACHE_DIR"])
    if os.environ["JAX_COMPILATION_CACHE_DIR"]:
        jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])


def pytest_unconfigure(config):
    for folder in _OWN_CACHE:
        shutil.rmtree(folder, ignore_errors=True)


# ---- the trainer's plumbing config ----------------------------------------------------------

#: Brax's trivial ``fast`` env compiles in seconds: the plumbing tests train on it. Six
#: iterations of 8 envs × 16 steps (the first a warm-up), φ_DCN on a 16-node graph.
FAST = TrainConfig(
    env="fast", episode_length=40, delay=5, num_envs=8, unroll_length=16, num_minibatches=4,
    update_epochs=2, total_steps=8 * 16 * 6, policy_hidden=(16,), value_hidden=(16,), dcn_every=2,
    shaping=ShapingConfig(graph_nodes=16, dcn_steps=2),
)

#: An env step inside iteration 3 (of 0–5) of a ``fast_config`` run: where ``fast_env`` poisons.
POISON_STEP = 3 * FAST.unroll_length + 5


@pytest.fixture(scope="module")
def bench(request):
    """The benchmark script named by the test module's ``BENCHMARK`` (e.g. ``"train_throughput"``)
    as a module; it imports its helpers as siblings, as when run as a script."""
    import importlib

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        yield importlib.import_module(f"benchmarks.{request.module.BENCHMARK}")
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


@pytest.fixture(scope="session")
def fast_config() -> TrainConfig:
    """:data:`FAST`: the small φ_DCN config of the trainer's plumbing tests."""
    return FAST


@pytest.fixture(scope="session")
def poison_step() -> int:
    """The global env step at which ``fast_env(poison)`` makes its field NaN (in iteration 3)."""
    return POISON_STEP


class Poison(Wrapper):
    """Makes one field NaN in every env at one global step (a counter that survives resets)."""

    def __init__(self, env, at: int, field: str):
        super().__init__(env)
        self.at, self.field = at, field

    def reset(self, rng):
        state = self.env.reset(rng)
        return state.replace(info={**state.info, "poison_t": jnp.zeros(())})

    def step(self, state, action):
        t = state.info["poison_t"] + 1
        out = self.env.step(state, action)
        bad = t == self.at
        if self.field == "reward":
            out = out.replace(reward=jnp.where(bad, jnp.nan, out.reward))
        else:
            out = out.replace(obs=jnp.where(bad, jnp.nan, out.obs))
        return out.replace(info={**out.info, "poison_t": t})


@pytest.fixture(scope="session")
def fast_env():
    """``fast_env(poison=None)``: ``fast_config``'s environment, with ``poison`` ("reward" or
    "observation") made NaN in every env at step :data:`POISON_STEP` if given."""
    def make(poison: str | None = None):
        env = envs.make_env("fast", delay=FAST.delay, episode_length=FAST.episode_length)
        return env if poison is None else Poison(env, POISON_STEP, poison)

    return make


# ---- a tiny env with known rewards ------------------------------------------------------------

class Countdown(Env):
    """obs = [t], reward r_t = t + 1, terminates after ``terminate_at`` steps (if set)."""

    def __init__(self, terminate_at=None):
        self.terminate_at = terminate_at

    def reset(self, rng):
        return State(pipeline_state=None, obs=jnp.zeros(1), reward=jnp.zeros(()), done=jnp.zeros(()), metrics={}, info={})

    def step(self, state, action):
        t = state.obs[0]
        done = jnp.zeros(()) if self.terminate_at is None else (t + 1 >= self.terminate_at).astype(jnp.float32)
        return state.replace(obs=state.obs + 1, reward=t + 1, done=done)

    @property
    def observation_size(self):
        return 1

    @property
    def action_size(self):
        return 1

    @property
    def backend(self):
        return "none"


class RandomStart(Countdown):
    """Countdown whose reset draws a random start time, to see which start states episodes get."""

    def reset(self, rng):
        start = jax.random.randint(rng, (), 0, 1000).astype(jnp.float32)
        return super().reset(rng).replace(obs=jnp.full(1, start))


@pytest.fixture(scope="session")
def toy_env():
    """``toy_env(delay, episode_length, terminate_at=None, random_start=False, num_envs=None)``:
    :class:`Countdown` (obs [t], reward t + 1; with ``random_start`` a random start time) under
    a time limit and the reward delay, auto-resetting over ``num_envs`` envs if given."""
    from brax.envs.wrappers.training import EpisodeWrapper

    def make(delay, episode_length, *, terminate_at=None, random_start=False, num_envs=None):
        base = (RandomStart if random_start else Countdown)(terminate_at=terminate_at)
        env = envs.DelayedRewardWrapper(EpisodeWrapper(base, episode_length, action_repeat=1), delay)
        return env if num_envs is None else envs.training_env(env, num_envs)

    return make


# ---- graphs of the PageRank and operator tests ------------------------------------------------


@contextlib.contextmanager
def float64():
    """Run a block with 64-bit JAX arrays (for comparisons at tight tolerance)."""
    if hasattr(jax, "enable_x64"):
        with jax.enable_x64(True):
            yield
    else:  # older JAX
        from jax.experimental import enable_x64

        with enable_x64():
            yield


def chain(n=12):
    A = np.zeros((n, n))
    A[np.arange(n - 1), np.arange(1, n)] = 1.0
    return A


def random_weighted(n=20, density=0.3, seed=0):
    rng = np.random.default_rng(seed)
    return rng.random((n, n)) * (rng.random((n, n)) < density) * 5.0


def bipartite(n_left=6, n_right=9, seed=1):
    rng = np.random.default_rng(seed)
    n = n_left + n_right
    A = np.zeros((n, n))
    A[:n_left, n_left:] = rng.random((n_left, n_right)) + 0.1
    A[n_left:, :n_left] = rng.random((n_right, n_left)) + 0.1
    return A


def dangling_heavy(n=16, seed=2):
    A = random_weighted(n, density=0.5, seed=seed)
    A[np.random.default_rng(seed).random(n) < 0.7] = 0.0  # most rows have no out-edge
    return A


def with_isolated(n=15, seed=3):
    A = random_weighted(n, density=0.4, seed=seed)
    for i in (0, 7, 14):
        A[i, :] = 0.0
        A[:, i] = 0.0
    return A


GRAPHS = {
    "chain": chain,
    "random": random_weighted,
    "bipartite": bipartite,
    "dangling_heavy": dangling_heavy,
    "isolated": with_isolated,
}


@pytest.fixture(params=sorted(GRAPHS))
def adjacency_matrix(request):
    return GRAPHS[request.param]()


def row_normalise(A):
    """D⁻¹A in numpy, dangling rows left at zero."""
    s = A.sum(axis=1, keepdims=True)
    return np.divide(A, s, out=np.zeros_like(A), where=s > 0)


def stationary_by_eigenvector(P, mu):
    """Reference ξ: the eigenvalue-1 left eigenvector of P_pr (dangling rows uniform), numpy."""
    n = P.shape[0]
    P_hat = np.where(P.sum(axis=1, keepdims=True) > 0, P, 1.0 / n)
    P_pr = (1 - mu) * P_hat + mu / n
    vals, vecs = np.linalg.eig(P_pr.T)
    v = np.real(vecs[:, np.argmin(np.abs(vals - 1.0))])
    return v / v.sum()


class ScriptedBraxEnv(Env):
    """A Brax env that pays ``rewards[t]`` and reports ``done = dones[t]`` on its t-th step: a
    scripted reward stream for :class:`dcnjax.envs.mujoco.DelayedRewardWrapper` (``done`` is
    termination or truncation, as Brax's EpisodeWrapper reports it)."""

    observation_size, action_size, backend = 1, 1, "jax"

    def __init__(self, rewards, dones):
        self.rewards, self.dones = jnp.asarray(rewards, jnp.float32), jnp.asarray(dones, jnp.float32)

    def reset(self, rng):
        zero = jnp.zeros(())
        return State(pipeline_state=jnp.zeros((), jnp.int32), obs=jnp.zeros(1), reward=zero, done=zero, metrics={},
                     info={})

    def step(self, state, action):
        t = state.pipeline_state
        return state.replace(pipeline_state=t + 1, reward=self.rewards[t], done=self.dones[t])
