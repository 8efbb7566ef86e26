"""The studies behind ``experiments/``: runs, their records and their reports.

- :mod:`~dcnjax.studies.mujoco`: the delayed-reward MuJoCo study (``experiments/mujoco_delayed.py``),
  and the study machinery the Atari one shares; :mod:`~dcnjax.studies.atari`: the Atari study
  (``experiments/atari.py``); :mod:`~dcnjax.studies.gymnasium_mujoco`: a MuJoCo study's final
  policies played on Gymnasium's MuJoCo v5 tasks (``experiments/evaluate_gymnasium.py``);
- :mod:`~dcnjax.studies.runs`, :mod:`~dcnjax.studies.checkpoint`,
  :mod:`~dcnjax.studies.compilation`: resumable chunked runs, orbax checkpoints, parallel
  ahead-of-time compilation; :mod:`~dcnjax.studies.archive`: a study's folder as one archive, to
  continue it elsewhere;
- :mod:`~dcnjax.studies.cli`: command lines from the config tree (tyro);
- :mod:`~dcnjax.studies.records`, :mod:`~dcnjax.studies.provenance`,
  :mod:`~dcnjax.studies.tables`, :mod:`~dcnjax.studies.figures`, :mod:`~dcnjax.studies.report`,
  :mod:`~dcnjax.studies.stats`, :mod:`~dcnjax.studies.published`: result records, provenance,
  tables, curves, ``table.md``, bootstrap statistics, the published scores beside ours.

Builds on :mod:`dcnjax.rl`, :mod:`dcnjax.envs` and the method; imports nothing of
:mod:`dcnjax.gymnasium`. Needs ``dcnjax[studies]``.
"""

from dcnjax import extras

extras.require("studies", "dcnjax.studies (the studies)", "tyro", "orbax.checkpoint", "matplotlib", "tqdm", "scipy")
