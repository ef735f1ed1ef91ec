"""The Python surface of crmap.Map and crmap.LidarModel: numpy in and out, checked shapes and dtypes,
clear errors that leave the map unchanged, bit-exact files."""
import math

import numpy as np
import pytest

import crmap


def wall_scan(n_rays=200, wall_x=2.05, seed=0):
    """Rays from the origin to a plane wall x = wall_x (a voxel face at 0.1 m), fanned over ±0.3 rad."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.3, 0.3, size=(n_rays, 2))
    d = np.stack([np.ones(n_rays), np.tan(a[:, 0]), np.tan(a[:, 1])], axis=1)
    return d * wall_x + rng.normal(0.0, 0.01, size=(n_rays, 1)) * d / np.linalg.norm(d, axis=1, keepdims=True)


def snapshot(m):
    v = m.voxels(with_belief=True)
    return {k: a.copy() for k, a in v.items()}


def same(a, b):
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_defaults_match_crm_md():
    m = crmap.Map()
    assert m.voxel_size_m == 0.1 and m.levels == 50 and m.num_voxels == 0
    # The default prior comes from a mean free path: mean 1 - exp(-s / lambda), discretised on 50 levels.
    assert m.prior_free_path_m == 2.0
    assert m.prior_mean == pytest.approx(1.0 - math.exp(-0.1 / 2.0), rel=0.1)
    assert m.prior_belief.shape == (50,) and m.prior_belief.sum() == pytest.approx(1.0, abs=1e-6)
    assert m.level_values[0] == 0.0 and m.level_values[-1] == 1.0
    uniform = crmap.Map(prior_mean=0.5)
    assert uniform.prior_std == pytest.approx(0.2945, abs=5e-5)  # crm.md §5, uniform prior, N = 50
    assert np.allclose(uniform.prior_belief, 0.02)


def test_queries_have_documented_shapes_and_dtypes():
    m = crmap.Map(levels=7)
    xyz = np.zeros((5, 3))
    assert m.mean(xyz).shape == (5,) and m.mean(xyz).dtype == np.float32
    assert m.std(xyz).shape == (5,) and m.std(xyz).dtype == np.float32
    assert m.belief(xyz).shape == (5, 7) and m.belief(xyz).dtype == np.float32
    assert m.state(xyz).dtype == np.uint8 and (m.state(xyz) == crmap.UNKNOWN).all()
    assert m.index_of(np.array([[0.049, 0.05, -0.051]])).tolist() == [[0, 1, -1]]


def test_float_arrays_of_either_byte_order_are_the_same_points():
    m = crmap.Map()
    pts = wall_scan(20)
    m.integrate_points(pts.astype(">f8"), np.zeros(3).astype(">f4"), crmap.LidarModel())
    native = crmap.Map()
    native.integrate_points(pts, np.zeros(3), crmap.LidarModel())
    assert same(snapshot(m), snapshot(native))
    assert np.array_equal(m.mean(pts.astype(">f4")), m.mean(pts.astype(np.float32)))


def test_a_threshold_that_is_not_a_number_is_a_type_error_naming_it():
    m = crmap.Map()
    for name in ("free_probability", "occupied_probability", "occupied_level", "unknown_std_fraction"):
        with pytest.raises(TypeError, match=name + ": expected a number, got str"):
            m.state(np.zeros((1, 3)), **{name: "a"})
        for flag in (True, np.bool_(True)):
            with pytest.raises(TypeError, match=name + ": expected a number"):
                m.state(np.zeros((1, 3)), **{name: flag})
    assert m.state(np.zeros((1, 3)), free_probability=np.float32(0.1)).shape == (1,)


def test_options_keep_bools_and_numbers_apart():
    # True is not a 1 m voxel nor a batch of one ray, and 0 is not "no": each is a TypeError.
    m = crmap.Map()
    pts = np.array([[2.0, 0.0, 0.0]])
    for bad in (True, np.bool_(False), np.array(True)):
        for make in (lambda: crmap.Map(voxel_size_m=bad), lambda: crmap.Map(levels=bad), lambda: crmap.Map(max_voxels=bad),
                     lambda: crmap.LidarModel(sigma_m=bad), lambda: crmap.StereoModel(focal_px=bad),
                     lambda: crmap.Integrator(m, max_rays_per_batch=bad),
                     lambda: m.integrate_points(pts, [0, 0, 0], crmap.LidarModel(), max_rays_per_batch=bad),
                     lambda: crmap.pose_sample_count(0.01, max_samples=bad), lambda: crmap.LossyChannel(loss=bad),
                     lambda: crmap.DeltaReceiver(crmap.Integrator(m), b"k" * 32, own_origin=bad, team=[1])):
            with pytest.raises(TypeError):
                make()
    for bad in (0, 1, 1.0):
        with pytest.raises(TypeError):
            crmap.Integrator(m, interleave_batches=bad)
        with pytest.raises(TypeError):
            m.voxels(with_belief=bad)
    with pytest.raises(TypeError):
        crmap.Map(levels=20.0)  # a whole number of levels
    # Numbers of any NumPy type, and NumPy bools for yes/no, are taken as they are.
    assert crmap.Map(voxel_size_m=np.float32(0.25), levels=np.int64(20), max_voxels=np.uint32(10**6)).levels == 20
    assert crmap.Map(voxel_size_m=1).voxel_size_m == 1.0
    assert crmap.Integrator(m, interleave_batches=np.bool_(False)).interleave_batches is False
    assert m.num_voxels == 0


@pytest.mark.parametrize(
    "bad, error",
    [
        (np.zeros((4, 2)), ValueError),
        (np.zeros(3), ValueError),
        (np.zeros((2, 3, 1)), ValueError),
        (np.zeros((4, 3), dtype=np.int64), TypeError),
        (np.zeros((4, 3), dtype=np.complex128), TypeError),
        ("points", TypeError),
    ],
)
def test_bad_point_arrays_raise_and_change_nothing(bad, error):
    m = crmap.Map()
    m.integrate_points(wall_scan(20), np.zeros(3), crmap.LidarModel())
    before = snapshot(m)
    with pytest.raises(error):
        m.integrate_points(bad, np.zeros(3), crmap.LidarModel())
    with pytest.raises(error):
        m.mean(bad)
    assert same(before, snapshot(m))


def test_bad_poses_origins_models_and_backends_raise_and_change_nothing():
    m = crmap.Map()
    lidar = crmap.LidarModel()
    pts = wall_scan(20)
    m.integrate_points(pts, np.zeros(3), lidar)
    before = snapshot(m)
    with pytest.raises(ValueError):
        m.integrate_points(pts, np.zeros(2), lidar)
    with pytest.raises(crmap.ConfigError, match="origin_world"):
        m.integrate_points(pts, np.array([np.nan, 0, 0]), lidar)
    with pytest.raises(ValueError):
        m.integrate_scan(pts, np.eye(3), lidar)
    scaled = np.eye(4)
    scaled[0, 0] = 2.0
    with pytest.raises(crmap.ConfigError, match="T_world_sensor"):
        m.integrate_scan(pts, scaled, lidar)
    with pytest.raises(crmap.ConfigError, match="backend"):
        m.integrate_points(pts, np.zeros(3), lidar, backend="quantum")
    with pytest.raises(TypeError, match="origin_world"):
        m.integrate_points(pts, [True, False, False], lidar)
    assert same(before, snapshot(m))
    # An origin of integers is three numbers like any other (points stay float arrays).
    a, b = crmap.Map(), crmap.Map()
    a.integrate_points(pts, [0, 0, 0], lidar)
    b.integrate_points(pts, np.zeros(3), lidar)
    assert same(snapshot(a), snapshot(b))


def test_an_empty_cloud_integrates_nothing_like_a_cloud_of_skipped_points():
    # A sensor facing open sky or a filter that kept nothing gives an empty scan: no rays, no change,
    # as a cloud whose every point is skipped.
    m = crmap.Map()
    lidar = crmap.LidarModel()
    m.integrate_points(wall_scan(20), np.zeros(3), lidar)
    before = snapshot(m)
    empty = m.integrate_scan(np.zeros((0, 3)), np.eye(4), lidar)
    skipped = m.integrate_scan(np.full((3, 3), np.nan), np.eye(4), lidar)
    assert (empty.rays, empty.voxel_updates, empty.points_skipped) == (0, 0, 0)
    assert (skipped.rays, skipped.voxel_updates, skipped.points_skipped) == (0, 0, 3)
    assert same(before, snapshot(m))


@pytest.mark.parametrize(
    "kwargs",
    [dict(sigma_m=0.0), dict(sigma_m=math.nan), dict(max_range_m=-1.0), dict(spurious_rate=0.0), dict(spurious_rate=1.0)],
)
def test_bad_lidar_models_are_rejected(kwargs):
    with pytest.raises(crmap.ConfigError):
        crmap.LidarModel(**kwargs)


@pytest.mark.parametrize(
    "kwargs", [dict(voxel_size_m=0.0), dict(voxel_size_m=math.inf), dict(levels=1), dict(levels=1000),
               dict(prior_mean=1.0), dict(prior_mean=-0.1), dict(prior_free_path_m=0.0), dict(prior_strength=0.0), dict(free_probability=0.9, occupied_probability=0.5)]
)
def test_bad_map_options_are_rejected(kwargs):
    with pytest.raises(crmap.ConfigError):
        crmap.Map(**kwargs)


def test_float32_float64_and_strided_inputs_give_the_same_map():
    pts64 = wall_scan(100).astype(np.float32).astype(np.float64)
    maps = []
    for pts in (pts64, pts64.astype(np.float32), np.asfortranarray(pts64), np.hstack([pts64, pts64])[:, :3]):
        m = crmap.Map()
        m.integrate_points(pts, np.zeros(3), crmap.LidarModel())
        maps.append(snapshot(m))
    assert all(same(maps[0], s) for s in maps[1:])


def test_scan_with_pose_equals_points_in_world_frame():
    pts = wall_scan(100)
    T = np.eye(4)
    T[:3, 3] = [1.0, -2.0, 0.5]  # a translation: exact in binary for these offsets
    a, b = crmap.Map(), crmap.Map()
    a.integrate_points(pts + T[:3, 3], T[:3, 3], crmap.LidarModel())
    b.integrate_scan(pts, T, crmap.LidarModel())
    assert same(snapshot(a), snapshot(b))


def test_nonfinite_points_are_skipped_and_counted():
    pts = wall_scan(10)
    pts[3] = np.nan
    pts[5, 1] = np.inf
    s = crmap.Map().integrate_points(pts, np.zeros(3), crmap.LidarModel())
    assert s.points_skipped == 2 and s.rays == 8 and s.returns == 8 and s.voxel_updates > 0


def test_a_wall_seen_repeatedly_is_occupied_with_free_space_before_and_unknown_behind():
    m = crmap.Map(voxel_size_m=0.1)
    lidar = crmap.LidarModel(sigma_m=0.01)
    for k in range(40):
        m.integrate_points(wall_scan(400, seed=k), np.zeros(3), lidar)
    probe = np.array([[2.1, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.1, 0.0], [2.8, 0.0, 0.0]])
    st = m.state(probe)
    assert st.tolist() == [crmap.OCCUPIED, crmap.FREE, crmap.FREE, crmap.UNKNOWN]
    sd = m.std(probe)
    assert sd[0] < 0.5 * m.prior_std and sd[1] < 0.5 * m.prior_std
    assert sd[3] == pytest.approx(m.prior_std, rel=1e-3)  # never reached: still the prior


def test_state_thresholds_can_be_overridden_per_call():
    m = crmap.Map()
    for k in range(10):
        m.integrate_points(wall_scan(400, seed=k), np.zeros(3), crmap.LidarModel(sigma_m=0.01))
    p = np.array([[1.0, 0.0, 0.0]])
    assert m.state(p)[0] == crmap.FREE
    assert m.state(p, free_probability=0.0, occupied_probability=1.0)[0] == crmap.UNKNOWN
    with pytest.raises(crmap.ConfigError):
        m.state(p, free_probability=0.9, occupied_probability=0.1)


def test_copy_is_deep():
    m = crmap.Map()
    m.integrate_points(wall_scan(50), np.zeros(3), crmap.LidarModel())
    c = m.copy()
    before = snapshot(m)
    c.integrate_points(wall_scan(50, seed=3), np.zeros(3), crmap.LidarModel())
    assert same(before, snapshot(m)) and not same(before, snapshot(c))


def test_voxel_budget_raises_capacity_error_and_changes_nothing():
    m = crmap.Map(max_voxels=30)
    with pytest.raises(crmap.CapacityError, match="max_voxels = 30"):
        m.integrate_points(wall_scan(200), np.zeros(3), crmap.LidarModel())
    assert m.num_voxels == 0


def test_a_frame_of_copies_of_one_ray_says_what_the_ray_says_once_with_frame_evidence():
    lidar = crmap.LidarModel(sigma_m=0.03, max_range_m=10.0)
    ray = np.array([[2.0, 0.0, 1.0]])
    once, framed, independent = (crmap.Map(voxel_size_m=0.1, compact_tolerance=0.0) for _ in range(3))
    crmap.Integrator(once, backend="cpu").integrate_points(ray, [0.0, 0.0, 1.0], lidar)
    integ = crmap.Integrator(framed, backend="cpu", frame_evidence_rays=1)
    assert integ.frame_evidence_rays == 1
    integ.integrate_points(np.repeat(ray, 20, axis=0), [0.0, 0.0, 1.0], lidar)
    crmap.Integrator(independent, backend="cpu").integrate_points(np.repeat(ray, 20, axis=0), [0.0, 0.0, 1.0], lidar)
    probe = np.array([[1.0, 0.0, 1.0], [2.0, 0.0, 1.0]])
    # float32 factors renormalised: a few ulps of the largest mass
    np.testing.assert_allclose(framed.belief(probe), once.belief(probe), atol=2e-6, rtol=1e-5)
    assert independent.mean(probe)[1] > framed.mean(probe)[1] + 0.1  # twenty independent hits say more


def test_the_occupied_level_decides_which_share_of_blocked_rays_is_an_obstacle():
    m = crmap.Map(voxel_size_m=0.1)
    lidar = crmap.LidarModel(sigma_m=0.03, max_range_m=10.0)
    m.integrate_points(np.array([[2.0, 0.0, 1.0]]), [0.0, 0.0, 1.0], lidar, backend="cpu")  # one return
    wall = np.array([[2.0, 0.0, 1.0]])
    p_half = m.belief(wall)[0][np.arange(50) / 49.0 > 0.5].sum()
    p_low = m.belief(wall)[0][np.arange(50) / 49.0 > 0.05].sum()
    assert p_low > p_half
    # Between the two probabilities, the level decides the call.
    threshold = 0.5 * (p_low + p_half)
    assert m.state(wall, occupied_probability=threshold, occupied_level=0.05)[0] == crmap.OCCUPIED
    assert m.state(wall, occupied_probability=threshold, occupied_level=0.5)[0] != crmap.OCCUPIED
    with pytest.raises(crmap.ConfigError):
        m.state(wall, occupied_level=1.0)


def test_models_are_values_that_copy_pickle_and_repr_as_they_are_made():
    import copy
    import pickle
    lidar = crmap.LidarModel(sigma_m=0.02, max_range_m=12.5, spurious_rate=0.03, sigma_per_m=0.001)
    stereo = crmap.StereoModel(focal_px=500.0, baseline_m=0.12, sigma_disparity_px=0.4, max_range_m=6.0)
    for model in (lidar, stereo):
        for twin in (copy.copy(model), copy.deepcopy(model), pickle.loads(pickle.dumps(model))):
            assert type(twin) is type(model) and repr(twin) == repr(model)
        assert eval(repr(model), {"LidarModel": crmap.LidarModel, "StereoModel": crmap.StereoModel}).__repr__() == repr(model)
    assert repr(lidar) == "LidarModel(sigma_m=0.02, max_range_m=12.5, spurious_rate=0.03, sigma_per_m=0.001)"
    assert "storage='float32'" in repr(crmap.Map())
