"""The host loop: a run on a :class:`~dcnjax.envs.host.HostVectorEnv` with the env stepped
*around* the compiled program (``loop="host"``; :mod:`dcnjax.envs.host` says how), built on the
trainer.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dcnjax.envs.host import HostVectorEnv
from dcnjax.rl.host_rollout import HostBatch, step_keys
from dcnjax.rl.trainer import iteration_keys


class HostLoop:
    """A run on a :class:`~dcnjax.envs.host.HostVectorEnv` with the env stepped *around* the program: each
    iteration a Python loop acts with a jitted policy step (the trainer's own keys), steps the
    host envs, and hands the batch to the jitted iteration, an input beside the state (the
    trainer's ``step``, which replays it: :func:`~dcnjax.rl.host_rollout.replay`). The results equal
    :func:`~dcnjax.rl.host_rollout.collect`'s to float tolerance; ``benchmarks/atari_throughput.py`` compares their speed.

    ``make_trainer`` is :func:`dcnjax.rl.trainer.make_trainer` (passed in); its other keyword
    arguments go with ``trainer_kwargs``.
    """

    def __init__(self, make_trainer, config, env: HostVectorEnv, *, overlap: bool = True, **trainer_kwargs):
        self.env, self.config, self.overlap = env, config, overlap
        self.trainer = make_trainer(config, env=env, **trainer_kwargs)
        self.unroll = config.unroll_length * config.unrolls_per_batch
        actor = self.trainer.actor
        self._init = jax.jit(jax.vmap(self.trainer.init))
        self._step = jax.jit(jax.vmap(self.trainer.step, in_axes=(0, None, 0)))
        self._act = jax.jit(jax.vmap(actor.act))
        self._advance = jax.jit(jax.vmap(lambda obs, sent: env.transfer.unpack(obs, sent).obs))
        self._step_keys = jax.jit(jax.vmap(lambda key: step_keys(iteration_keys(key)[1], self.unroll)))

    def init(self, keys, arms=None):
        return self._init(keys, arms)

    def collect(self, state) -> HostBatch:
        """One batch of every seed's envs under the state's policy, stepped on the host. With
        ``overlap`` and two seeds or more, the seeds go in two halves, each half's envs
        stepping while the device acts for the other (Sebulba's two halves in flight); a seed's
        steps are its own either way."""
        seeds = len(np.asarray(state.env_state.slot))
        halves = [np.arange(seeds // 2), np.arange(seeds // 2, seeds)] if self.overlap and seeds > 1 else [np.arange(seeds)]
        pick = lambda tree, half: jax.tree.map(lambda x: x[half], tree)
        keys = self._step_keys(state.key)
        parts = [dict(slots=np.asarray(state.env_state.slot)[h], params=pick(state.params, h),
                      normalizer=pick(state.normalizer, h), obs=state.env_state.obs[h], keys=keys[h],
                      actions=[], raw_actions=[], log_probs=[], shipped=[]) for h in halves]

        def act_and_send(part, t):
            act = self._act(part["params"], part["normalizer"], part["obs"], part["keys"][:, t])
            action = np.asarray(act.action)  # waits for this half's policy step only
            self.env.pool.send(part["slots"], action)
            part["actions"].append(action), part["raw_actions"].append(act.raw_action), part["log_probs"].append(act.log_prob)

        def receive(part):
            sent = self.env.pool.recv(part["slots"])
            part["shipped"].append(sent)
            part["obs"] = self._advance(part["obs"], sent)  # the observations on the device, from what was shipped

        for t in range(self.unroll):
            for part in parts:  # while one half's envs step, the device acts for the next
                act_and_send(part, t)
            for part in parts:
                receive(part)
        joined = lambda name, stack: np.concatenate([stack(p[name]) for p in parts])
        kind = type(parts[0]["shipped"][0])  # the transfer's NamedTuple
        return HostBatch(
            action=joined("actions", lambda xs: np.stack(xs, axis=1)),
            raw_action=jnp.concatenate([jnp.stack(p["raw_actions"], axis=1) for p in parts]),
            log_prob=jnp.concatenate([jnp.stack(p["log_probs"], axis=1) for p in parts]),
            steps=kind(*(np.concatenate([np.stack([getattr(s, name) for s in p["shipped"]], axis=1) for p in parts])
                         for name in kind._fields)),
        )

    def iterate(self, state, index: int):
        """One iteration of every seed: the host's batch, then the program's update."""
        return self._step(state, jnp.asarray(index, jnp.int32), self.collect(state))

    def train(self, keys, arms=None):
        """Every iteration from ``init``; returns the final state and the metrics ``(seeds, iterations)``."""
        state, history = self.init(keys, arms), []
        for index in range(self.trainer.num_iterations):
            state, metrics = self.iterate(state, index)
            history.append(metrics)
        return state, {k: np.stack([np.asarray(m[k]) for m in history], axis=1) for k in history[0]}
