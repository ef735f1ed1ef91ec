"""The evaluation suite (crm.md §6) for experiments: scenarios with exact truth, the metrics, plots.

    import crmap.evaluation as ev
    r = ev.run("default", sigma_voxels=1.0)        # dict: mae_crm, mae_logodds, ..., series, slice
    ev.plot(r, "plots/")                           # PNGs (matplotlib)
    s = ev.sweep()                                 # dict: rows, markdown; SweepOptions' noise levels
    ev.error_stats(truth, mean, std)               # MAE, Pearson r(|e|, σ), Ic(1), Ic(2)
    ev.confusion(truth, states, mean, std)         # states against truth
    ev.ray_consistency(m, points_world, origin_world, max_range_m)

The scenarios and metrics run in the C++ library (libcrmap_eval), the same code as `crmap eval`.
"""
import json

import numpy as np

from . import _crmap
from .plots import plot  # noqa: F401  (re-exported)

# The scenario run() and sweep() run when none is named: the C++ ScenarioOptions' default; and the
# noise levels of a sweep when none are given: the C++ SweepOptions' default.
_DEFAULT_SCENARIO = _crmap._cpp_defaults()["ScenarioOptions"]["name"]
_DEFAULT_SIGMAS_VOXELS = _crmap._cpp_defaults()["SweepOptions"]["sigmas_voxels"]


def scenarios():
    """The scenario names run() accepts, with what each does."""
    return {n: _crmap._scenario_description(n) for n in _crmap._scenario_names()}


def run(scenario=_DEFAULT_SCENARIO, **options):
    """Runs one scenario: a CRM map and two log-odds maps (OctoMap's default model, the ramp model) fed
    the same simulated rays, every metric after every scan. Returns the result as a dict. Options (the
    C++ ScenarioOptions' defaults when left out): voxel_size_m, sigma_voxels, rounds, seed, backend,
    slice_z_m, prior_mean (0: the mean free path's prior), frame_evidence_rays."""
    return json.loads(_crmap._run_scenario(scenario, **options))


def sweep(sigmas_voxels=_DEFAULT_SIGMAS_VOXELS, *, scenario=_DEFAULT_SCENARIO, **options):
    """The scenario at each noise level (in voxel sizes; the C++ SweepOptions' levels when none are given):
    dict with `rows` and a `markdown` table."""
    sig = [float(s) for s in sigmas_voxels]
    if not sig:
        raise ValueError("sweep: needs at least one noise level")
    if "sigma_voxels" in options:
        raise TypeError("sweep: the noise levels are sigmas_voxels, not sigma_voxels")
    return json.loads(_crmap._run_scenario(scenario, sweep=sig, **options))


def _series(x, name):
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {a.shape}")
    return a.tolist()


def error_stats(truth, mean, std):
    """e = truth − mean per voxel: MAE, Pearson r(|e|, σ), Ic(γ) = Σ max(0, |e| − γσ) for γ = 1, 2."""
    return _crmap._error_stats(_series(truth, "truth"), _series(mean, "mean"), _series(std, "std"))


def confusion(truth, states, mean, std):
    """Planner states (crmap.UNKNOWN, FREE, OCCUPIED) against binary truth (a value ≥ 0.5 counts as
    occupied): counts[truth][state], rates, and Ic(γ = 1) split by state."""
    st = np.asarray(states)
    if st.ndim != 1:
        raise ValueError(f"states: expected a 1-D array, got shape {st.shape}")
    return _crmap._confusion(_series(truth, "truth"), [int(v) for v in st], _series(mean, "mean"), _series(std, "std"))


def ray_consistency(map, points_world, origin_world, max_range_m):
    """The share of held-out rays (origin to each point closer than max_range_m) whose voxels before the
    return are all free and whose return voxel is occupied in `map` (crm.md §6)."""
    return _crmap._ray_consistency(map, points_world, origin_world, max_range_m)
