"""PPO with the shaping: one compiled training program (Algorithm 1) and what it is made of.

- :mod:`~dcnjax.rl.trainer`: ``make_trainer`` / ``make_train``, Algorithm 1's stages;
- :mod:`~dcnjax.rl.config`: the ``TrainConfig`` tree and its presets;
- :mod:`~dcnjax.rl.ppo`, :mod:`~dcnjax.rl.policy`, :mod:`~dcnjax.rl.rollout`,
  :mod:`~dcnjax.rl.advantages`, :mod:`~dcnjax.rl.reward_normalization`,
  :mod:`~dcnjax.rl.evaluation`: PPO's update, the actor-critics, experience collection on
  device, GAE and the δ-mix, reward normalisation, in-program evaluation;
- :mod:`~dcnjax.rl.arms`: the method settings a run takes as data (several methods in one
  program); :mod:`~dcnjax.rl.devices`: the device mesh the trainer splits the envs over;
- :mod:`~dcnjax.rl.health`, :mod:`~dcnjax.rl.diagnostics`: in-program NaN/inf checks and the
  shaping diagnostics;
- :mod:`~dcnjax.rl.host_rollout`, :mod:`~dcnjax.rl.host_loop`: training on envs stepped on the
  host (:mod:`dcnjax.envs.host`), inside the program or around it.

Builds on the method (:mod:`dcnjax`) and the environments (:mod:`dcnjax.envs`); imports nothing
of :mod:`dcnjax.studies` or :mod:`dcnjax.gymnasium`. The trainer is built on Brax's PPO networks
and steps the MJX envs: it needs ``dcnjax[mjx]``.
"""

from dcnjax import extras
from dcnjax.envs import brax_compat

extras.require("mjx", "dcnjax.rl (the trainer)", "brax", "mujoco", "mujoco.mjx")
brax_compat.quiet_imports()  # before any of its modules imports Brax, which imports MJX
