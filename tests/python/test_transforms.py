"""Quaternion and roll-pitch-yaw helpers (crmap.transforms) against known rotations, the Hamilton
product, round trips and both component orders; poses as users have them (a quaternion printed to 4
decimals, a float32 matrix) through the bindings."""
import warnings

import numpy as np
import pytest

import crmap
from test_backends import room_like_points

S45 = np.sqrt(0.5)  # sin 45° = cos 45°


def hamilton(a, b):
    """a ⊗ b for quaternions in (w, x, y, z): the rotation b, then a."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def random_wxyz(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def test_ninety_degrees_about_z_in_both_orders():
    Rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    for q, order in (([0.0, 0.0, S45, S45], "xyzw"), ([S45, 0.0, 0.0, S45], "wxyz")):
        T = crmap.pose_from_quaternion([1.0, 2.0, 3.0], q, order=order)
        assert T.shape == (4, 4) and T.dtype == np.float64
        np.testing.assert_allclose(T[:3, :3], Rz90, atol=1e-15)
        np.testing.assert_array_equal(T[:3, 3], [1.0, 2.0, 3.0])
        np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
        np.testing.assert_allclose(T[:3, :3] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)  # x turns into y
    # 180° about x: (x, y, z) → (x, −y, −z).
    np.testing.assert_allclose(crmap.pose_from_quaternion([0, 0, 0], [1, 0, 0, 0])[:3, :3], np.diag([1.0, -1.0, -1.0]),
                               atol=1e-15)


def test_orders_name_the_same_rotation_and_are_not_guessed():
    rng = np.random.default_rng(3)
    for _ in range(20):
        w, x, y, z = random_wxyz(rng)
        a = crmap.pose_from_quaternion([0, 0, 0], [x, y, z, w], order="xyzw")
        b = crmap.pose_from_quaternion([0, 0, 0], [w, x, y, z], order="wxyz")
        np.testing.assert_allclose(a, b, atol=1e-15)
    # The same four numbers in the two orders are different rotations: nothing is inferred.
    q = [0.1, 0.2, 0.3, 0.9]
    assert not np.allclose(crmap.pose_from_quaternion([0, 0, 0], q, order="xyzw"),
                           crmap.pose_from_quaternion([0, 0, 0], q, order="wxyz"))


def test_composition_is_the_hamilton_product():
    rng = np.random.default_rng(7)
    for _ in range(20):
        a, b = random_wxyz(rng), random_wxyz(rng)
        Ra = crmap.pose_from_quaternion([0, 0, 0], a, order="wxyz")[:3, :3]
        Rb = crmap.pose_from_quaternion([0, 0, 0], b, order="wxyz")[:3, :3]
        Rab = crmap.pose_from_quaternion([0, 0, 0], hamilton(a, b), order="wxyz")[:3, :3]
        np.testing.assert_allclose(Ra @ Rb, Rab, atol=1e-14)
        np.testing.assert_allclose(Rab.T @ Rab, np.eye(3), atol=1e-14)
        assert np.linalg.det(Rab) == pytest.approx(1.0, abs=1e-14)


def test_round_trip_in_both_orders():
    rng = np.random.default_rng(11)
    qs = [random_wxyz(rng) for _ in range(200)]
    # Near 180°, where w ≈ 0 and the trace branch would divide by ~0: about x, y and z.
    qs += [np.array([1e-9, 1.0, 0.0, 0.0]), np.array([1e-9, 0.0, 1.0, 0.0]), np.array([0.0, 0.0, S45, S45])]
    for wxyz in qs:
        wxyz = wxyz / np.linalg.norm(wxyz)
        want = wxyz if wxyz[0] >= 0 else -wxyz  # q and −q are one rotation; w >= 0 is returned
        T = crmap.pose_from_quaternion([0.5, -1.0, 2.0], wxyz, order="wxyz")
        got = crmap.quaternion_from_pose(T, order="wxyz")
        if abs(want[0]) < 1e-8:  # w = 0: q and −q both have w >= 0
            got = got * np.sign(got @ want)
        np.testing.assert_allclose(got, want, atol=1e-12)
        np.testing.assert_allclose(crmap.quaternion_from_pose(T), got[[1, 2, 3, 0]], atol=0)
        np.testing.assert_allclose(crmap.pose_from_quaternion(T[:3, 3], got, order="wxyz"), T, atol=1e-14)


def test_unnormalised_quaternions_are_normalised():
    q = np.array([0.0, 0.0, S45, S45])
    np.testing.assert_allclose(crmap.pose_from_quaternion([0, 0, 0], 3.5 * q), crmap.pose_from_quaternion([0, 0, 0], q),
                               atol=1e-15)
    np.testing.assert_allclose(crmap.pose_from_quaternion([0, 0, 0], -q), crmap.pose_from_quaternion([0, 0, 0], q),
                               atol=1e-15)
    # Components whose squares overflow or vanish are the same rotation, without a NumPy warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for factor in (1e200, 1e-200):
            np.testing.assert_allclose(crmap.pose_from_quaternion([0, 0, 0], factor * q),
                                       crmap.pose_from_quaternion([0, 0, 0], q), atol=1e-15)


def test_quaternion_from_pose_refuses_a_4x4_that_is_not_a_pose():
    T = crmap.pose_from_quaternion([1, 2, 3], [0, 0, S45, S45])
    T[3] = [1, 2, 3, 4]
    with pytest.raises(crmap.ConfigError, match="last row"):
        crmap.quaternion_from_pose(T)


def test_roll_pitch_yaw_about_the_fixed_axes():
    np.testing.assert_allclose(crmap.pose_from_rpy([0, 0, 0], 0, 0, np.pi / 2),
                               crmap.pose_from_quaternion([0, 0, 0], [0, 0, S45, S45]), atol=1e-15)
    np.testing.assert_allclose(crmap.pose_from_rpy([0, 0, 0], np.pi / 2, 0, 0)[:3, :3] @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(crmap.pose_from_rpy([0, 0, 0], 0, np.pi / 2, 0)[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    # R = Rz(yaw) Ry(pitch) Rx(roll): roll first, then pitch, then yaw, as quaternions compose.
    r, p, y = 0.3, -0.2, 1.1
    qx = [np.cos(r / 2), np.sin(r / 2), 0, 0]
    qy = [np.cos(p / 2), 0, np.sin(p / 2), 0]
    qz = [np.cos(y / 2), 0, 0, np.sin(y / 2)]
    want = crmap.pose_from_quaternion([1, 2, 3], hamilton(qz, hamilton(qy, qx)), order="wxyz")
    np.testing.assert_allclose(crmap.pose_from_rpy([1, 2, 3], r, p, y), want, atol=1e-14)


def test_bad_arguments_name_themselves():
    with pytest.raises(crmap.ConfigError, match="order"):
        crmap.pose_from_quaternion([0, 0, 0], [0, 0, 0, 1], order="xyz")
    with pytest.raises(crmap.ConfigError, match="order"):
        crmap.quaternion_from_pose(np.eye(4), order="WXYZ")
    with pytest.raises(crmap.ConfigError, match="zero"):
        crmap.pose_from_quaternion([0, 0, 0], [0, 0, 0, 0])
    with pytest.raises(crmap.ConfigError, match="quaternion.*finite"):
        crmap.pose_from_quaternion([0, 0, 0], [0, np.nan, 0, 1])
    with pytest.raises(crmap.ConfigError, match="quaternion.*shape"):
        crmap.pose_from_quaternion([0, 0, 0], [0, 0, 1])
    with pytest.raises(crmap.ConfigError, match="translation"):
        crmap.pose_from_quaternion([0, np.inf, 0], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="orthonormal"):  # ConfigError is a ValueError
        crmap.quaternion_from_pose(np.diag([1.01, 1.0, 1.0, 1.0]))
    with pytest.raises(crmap.ConfigError, match="det"):
        crmap.quaternion_from_pose(np.diag([1.0, 1.0, -1.0, 1.0]))


def rounded_quaternion_matrix(wxyz, decimals=4):
    """What a user without these helpers does: print the quaternion, read it back and apply the
    unit-quaternion formula as if it were still unit (max |RᵀR − I| ~ 1e-4)."""
    w, x, y, z = np.round(wxyz, decimals)
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return T


def test_a_quaternion_printed_to_four_decimals_integrates():
    pts = room_like_points(600, seed=4)
    wxyz = np.array([0.9239, 0.0, 0.0, 0.3827]) + np.array([0.0, 0.00004, -0.00003, 0.00002])
    wxyz /= np.linalg.norm(wxyz)
    exact = crmap.pose_from_quaternion([0.2, -0.1, 1.0], wxyz, order="wxyz")
    lidar = crmap.LidarModel()
    want = crmap.Map().integrate_scan(pts, exact, lidar, backend="cpu")

    # Through the helper: the printed quaternion is normalised, an exact rotation.
    printed = np.round(wxyz, 4)
    T = crmap.pose_from_quaternion([0.2, -0.1, 1.0], printed, order="wxyz")
    m = crmap.Map()
    got = m.integrate_scan(pts, T, lidar, backend="cpu")
    assert got.measurements == want.measurements == 600 and m.num_voxels > 0

    # Straight from the formula (~1e-4 from orthonormal) and as float32: the bindings orthonormalise.
    raw = rounded_quaternion_matrix(wxyz)
    R = raw[:3, :3]
    assert 1e-5 < np.max(np.abs(R.T @ R - np.eye(3))) < 1e-3
    raw[:3, 3] = [0.2, -0.1, 1.0]
    for T_user in (raw, raw.astype(np.float32), exact.astype(np.float32)):
        m = crmap.Map()
        assert m.integrate_scan(pts, T_user, lidar, backend="cpu").measurements == 600
    for T_user in (raw, exact.astype(np.float32)):
        K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
        depth = np.full((48, 64), 2.0, np.float32)
        cam = crmap.StereoModel(focal_px=100, baseline_m=0.1)
        assert crmap.Map().integrate_depth_image(depth, K, T_user, cam).measurements == 48 * 64


def test_rotations_beyond_the_tolerance_are_rejected_naming_the_pose():
    T = np.eye(4)
    T[:3, :3] = np.diag([1.001, 1.0, 1.0])  # max |RᵀR − I| = 2e-3
    m = crmap.Map()
    with pytest.raises(crmap.ConfigError, match=r"T_world_sensor: rotation is not orthonormal .*max \|RᵀR − I\| = 0\.002"):
        m.integrate_scan(room_like_points(10, seed=1), T, crmap.LidarModel())
    assert m.num_voxels == 0
