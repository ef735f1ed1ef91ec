"""Pose uncertainty from Python: zero covariance is plain integration, the sample count
follows its formula, marginal and tempered differ, and bad covariances raise without changing the map."""
import numpy as np
import pytest

import crmap
from test_backends import room_like_points
from test_map_api import same, snapshot


def yaw_pose(x, y, yaw):
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:3, 3] = [x, y, 1.0]
    return T


def test_zero_covariance_is_plain_integration():
    pts = room_like_points(800, seed=1)
    T = yaw_pose(0.2, -0.1, 0.3)
    a, b = crmap.Map(), crmap.Map()
    a.integrate_scan(pts, T, crmap.LidarModel(), backend="cpu")
    b.integrate_scan(pts, T, crmap.LidarModel(), backend="cpu", pose_covariance=np.zeros((3, 3)))
    assert same(snapshot(a), snapshot(b))


def test_samples_per_ray_follow_the_formula():
    # M = ceil(4 σ² / ε²): σ_θ = 0.02 rad, ε = 0.01 rad gives 16.
    assert crmap.pose_sample_count(0.02**2, max_samples=64) == 16
    assert crmap.pose_sample_count(0.02**2) == 8  # the default cap
    assert crmap.pose_sample_count(0.0) == 1
    pts = room_like_points(500, seed=2)
    C = np.diag([0.05**2, 0.05**2, 0.02**2])
    m = crmap.Map()
    stats = crmap.Integrator(m, backend="cpu").integrate_scan(pts, yaw_pose(0, 0, 0), crmap.LidarModel(), pose_covariance=C,
                                                              max_samples=16)
    assert stats.measurements == 500
    assert stats.rays == 16 * 500


def test_marginal_and_tempered_differ_and_both_are_deterministic():
    pts = room_like_points(600, seed=3)
    C = np.diag([0.03**2, 0.03**2, 0.03**2])
    maps = {}
    for how in ("marginal", "tempered"):
        runs = []
        for _ in range(2):
            m = crmap.Map()
            crmap.Integrator(m, backend="cpu", pose_samples=how).integrate_scan(pts, yaw_pose(0, 0, 0.1), crmap.LidarModel(),
                                                                               pose_covariance=C)
            runs.append(snapshot(m))
        assert same(runs[0], runs[1])
        maps[how] = runs[0]
    assert not same(maps["marginal"], maps["tempered"])


def test_full_covariance_and_depth_images():
    C6 = np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 4e-4])
    depth = np.full((24, 32), 2.0, dtype=np.float32)
    K = np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    T = np.eye(4)
    m = crmap.Map()
    stats = m.integrate_depth_image(depth, K, T, crmap.StereoModel(focal_px=30.0, baseline_m=0.1), backend="cpu",
                                    pose_covariance=C6)
    assert stats.measurements == 24 * 32
    assert stats.rays == crmap.pose_sample_count(4e-4) * 24 * 32
    assert m.num_voxels > 0


@pytest.mark.parametrize("bad, err", [
    (np.ones((2, 2)), ValueError),
    (np.diag([0.01, 0.01, -0.01]), crmap.ConfigError),
    (np.array([[0.01, 0.02, 0], [0.02, 0.01, 0], [0, 0, 0.001]]), crmap.ConfigError),  # not PSD
    (np.array([[0.01, 0.001, 0], [0, 0.01, 0], [0, 0, 0.001]]), crmap.ConfigError),  # not symmetric
    (np.diag([0.01, np.nan, 0.001]), crmap.ConfigError),
])
def test_bad_covariances_raise_and_change_nothing(bad, err):
    m = crmap.Map()
    with pytest.raises(err):
        m.integrate_scan(room_like_points(100), np.eye(4), crmap.LidarModel(), pose_covariance=bad)
    assert m.num_voxels == 0
    with pytest.raises(crmap.ConfigError):
        crmap.Integrator(m, pose_samples="geometric")
