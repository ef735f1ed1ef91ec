"""The prior from the scene's mean free path λ (MapOptions::prior_free_path_m): properties, not figures.

The model (crm.md §1): an unknown voxel of edge s blocks a ray with chance 1 − e^(−s/λ), so the prior is
the same belief about the world at every voxel size, and a map with it learns from a far return at fine
voxels, where the uniform prior (every unknown voxel blocks half the rays) explains the return away.
"""
import math

import numpy as np
import pytest

import crmap
from crmap import prior_sweep

# The prior is a Beta(μκ, (1 − μ)κ) discretised on the map's levels, so its realised mean differs from μ
# by the discretisation: measured within 8 % of μ for s/λ in [0.0025, 1.6] at 50 levels; 10 % is the bound.
DISCRETISATION_REL = 0.10


@pytest.mark.parametrize("lam", [0.25, 1.0, 8.0])
def test_prior_mean_follows_the_free_path_at_every_voxel_size(lam):
    sizes = [0.02, 0.05, 0.1, 0.2, 0.4]
    means = [crmap.Map(voxel_size_m=s, prior_mean=0.0, prior_free_path_m=lam).prior_mean for s in sizes]
    for s, m in zip(sizes, means):
        assert m == pytest.approx(-math.expm1(-s / lam), rel=DISCRETISATION_REL), (s, lam)
    assert all(a < b for a, b in zip(means, means[1:]))  # coarser voxels block more


def test_an_explicit_prior_mean_ignores_the_free_path():
    a = crmap.Map(voxel_size_m=0.02, prior_mean=0.1, prior_free_path_m=0.25)
    b = crmap.Map(voxel_size_m=0.4, prior_mean=0.1, prior_free_path_m=8.0)
    assert a.prior_mean == b.prior_mean
    assert a.prior_free_path_m == 0.25  # kept, unused


def test_bad_free_paths_are_rejected():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(crmap.ConfigError):
            crmap.Map(voxel_size_m=0.1, prior_mean=0.0, prior_free_path_m=bad)


def far_frame(z=1.5, h=48, w=64):
    """A wall at depth z seen by a small pinhole camera."""
    K = np.array([[80.0, 0, (w - 1) / 2], [0, 80.0, (h - 1) / 2], [0, 0, 1]])
    return np.full((h, w), z, dtype=np.float32), K


def moved_after_one_frame(**prior):
    m = crmap.Map(voxel_size_m=0.02, **prior)
    depth, K = far_frame()
    cam = crmap.StereoModel(focal_px=80.0, baseline_m=0.1, sigma_disparity_px=0.3, max_range_m=3.0, min_range_m=0.3)
    m.integrate_depth_image(depth, K, np.eye(4), cam, backend="cpu")
    v = m.voxels()
    assert len(v["mean"]) > 0
    moved = np.abs(v["mean"].astype(float) - m.prior_mean)
    wall = m.mean(np.array([[0.0, 0.0, 1.5]]))[0]
    return float(moved.max()), float(wall), m.prior_mean


def test_a_free_path_prior_learns_from_one_far_return_at_fine_voxels():
    # 1.5 m at 2 cm voxels: 75 unknown voxels before the return.
    moved, wall, pm = moved_after_one_frame(prior_mean=0.0)  # λ at its library default
    assert moved > 0.05
    assert wall > pm + 0.05  # the wall itself is what moved up
    # The contrast that makes the check mean something: the uniform prior explains the same return as
    # spurious (0.5^75), so no voxel moves.
    moved_uniform, _, _ = moved_after_one_frame(prior_mean=0.5)
    assert moved_uniform < 0.05


def test_the_sweep_runs_and_reports_its_commands(tmp_path):
    # The prior table alone (no data set): every prior, every voxel size, and how to reproduce it.
    out = tmp_path / "p.json"
    md = tmp_path / "p.md"
    assert prior_sweep.main(["--data", str(tmp_path), "--sets", "", "--lambdas", "1,4", "--json", str(out),
                             "--markdown", str(md)]) == 0
    import json
    r = json.loads(out.read_text())
    labels = {row["prior"] for row in r["prior_std"]}
    assert labels == {"λ=1", "λ=4", "uniform 0.5", "mean 0.1"}
    assert "python3 -m crmap.prior_sweep" in r["commands"]["prior_std"]
    assert "Produced by" in md.read_text()
