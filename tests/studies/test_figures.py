"""dcnjax.studies.figures: the curves and diagnostics figures are written as PNGs from records alone."""

import warnings

import numpy as np

from dcnjax.rl import diagnostics
from dcnjax.studies import figures

PNG = b"\x89PNG\r\n\x1a\n"


def records(envs=("hopper", "walker2d"), methods=("none", "dcn"), seeds=(0, 1), iterations=6):
    rng = np.random.default_rng(0)
    out = []
    for env in envs:
        for method in methods:
            for seed in seeds:
                returns = np.cumsum(rng.uniform(0, 1, iterations))
                returns[0] = np.nan  # no episode finished in the warm-up
                out.append({"env": env, "method": method, "seed": seed, "true_returns": returns.tolist(),
                            "env_steps": (768.0 * np.arange(1, iterations + 1)).tolist(),
                            "metrics": {name: rng.uniform(0, 1, iterations).tolist() for name in diagnostics.NAMES}})
    return out


def test_curves_and_diagnostics_are_pngs_and_differ_with_the_data(tmp_path):
    figures.plot_curves(records(), tmp_path / "curves.png")
    figures.plot_diagnostics(records(), tmp_path / "diagnostics.png")
    curves, diags = (tmp_path / "curves.png").read_bytes(), (tmp_path / "diagnostics.png").read_bytes()
    assert curves[:8] == PNG and diags[:8] == PNG and curves != diags
    figures.plot_curves(records(envs=("hopper",)), tmp_path / "one.png")  # one panel: another figure
    assert (tmp_path / "one.png").read_bytes() != curves
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically: no temporary file left


def test_diagnostics_plot_an_undefined_metric_without_a_warning(tmp_path):
    """A constant Φ's Spearman is NaN at every iteration, and one arm's metric may be undefined at
    some iterations only: nothing is drawn there, and nothing warns (numpy's empty-slice mean did)."""
    recs = records(methods=("dcn",)) + [{**r, "arm": "φ_DCN · constant"} for r in records(methods=("dcn",))]
    for r in recs:  # each records() call builds its own dicts: nothing shared to copy
        if "arm" in r:
            r["metrics"]["potential_return_spearman"] = [float("nan")] * 6
        else:
            r["metrics"]["potential_return_spearman"] = [0.5, 0.5, float("nan"), 0.5, 0.5, 0.5]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        figures.plot_diagnostics(recs, tmp_path / "diagnostics.png")
    assert (tmp_path / "diagnostics.png").read_bytes()[:8] == PNG
