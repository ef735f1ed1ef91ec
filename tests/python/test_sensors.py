"""Sensors from Python: the stereo model and camera frontends, and every reader on the real files."""
import numpy as np
import pytest

import crmap
from conftest import data_dir, need_octomap


def need(rel):
    p = data_dir() / rel
    if not p.exists():
        pytest.skip(f"real data not found at {p}")
    return p


def test_stereo_model_validates_and_reports_depth_sigma():
    m = crmap.StereoModel(focal_px=500, baseline_m=0.1, sigma_disparity_px=0.5)
    assert m.sigma_depth_m(2.0) == pytest.approx(4.0 * 0.5 / 50.0)  # depth² σ_d / (f b), crm.md §3
    for bad in (dict(focal_px=0), dict(baseline_m=-1), dict(sigma_disparity_px=np.nan), dict(spurious_rate=1.0),
                dict(min_range_m=10.0, max_range_m=5.0)):
        with pytest.raises(crmap.ConfigError):
            crmap.StereoModel(**bad)


def plane_depth(h=48, w=64, z=2.0):
    return np.full((h, w), z, dtype=np.float32)


K = np.array([[80.0, 0, 31.5], [0, 80.0, 23.5], [0, 0, 1]])


def test_depth_image_of_a_plane_marks_it_and_the_space_before_it():
    m = crmap.Map(voxel_size_m=0.1, prior_mean=0.1)
    cam = crmap.StereoModel(focal_px=80.0, baseline_m=0.1, sigma_disparity_px=0.1, max_range_m=5.0)
    for _ in range(10):
        s = m.integrate_depth_image(plane_depth(z=2.05), K, np.eye(4), cam, backend="cpu")
    assert s.rays == 48 * 64 and s.returns == 48 * 64
    st = m.state(np.array([[0.0, 0.0, 2.1], [0.0, 0.0, 1.0], [0.0, 0.0, 3.0]]))
    assert st.tolist() == [crmap.OCCUPIED, crmap.FREE, crmap.UNKNOWN]


def test_depth_image_arguments_are_checked():
    m = crmap.Map()
    cam = crmap.StereoModel()
    with pytest.raises(ValueError):
        m.integrate_depth_image(np.zeros(10, np.float32), K, np.eye(4), cam)
    with pytest.raises(TypeError):
        m.integrate_depth_image(np.zeros((4, 4), np.int32), K, np.eye(4), cam)
    with pytest.raises(ValueError):
        m.integrate_depth_image(plane_depth(), np.eye(4), np.eye(4), cam)
    with pytest.raises(crmap.ConfigError, match="K"):
        m.integrate_depth_image(plane_depth(), np.array([[80.0, 1, 31.5], [0, 80, 23.5], [0, 0, 1]]), np.eye(4), cam)
    with pytest.raises(crmap.ConfigError, match="invalid"):
        m.integrate_depth_image(plane_depth(), K, np.eye(4), cam, invalid="maybe")
    with pytest.raises(TypeError, match="sensor"):
        m.integrate_depth_image(plane_depth(), K, np.eye(4), "kinect")
    assert m.num_voxels == 0
    s = m.integrate_depth_image(np.zeros((4, 4), np.float32), K, np.eye(4), cam, invalid="no_return")
    assert s.no_returns == 16


def test_hku_pcd_and_poses():
    d = need("lidar3d_hku1")
    pts = crmap.read_pcd(d / "Scans" / "000000.pcd")
    assert pts.shape == (3430, 3) and pts.dtype == np.float32  # WIDTH in the file's header
    poses = crmap.read_kitti_poses(d / "optimized_poses.txt")
    assert len(poses) == 314 and poses[0].shape == (4, 4)
    flags = crmap.find_veiling_points(pts)
    assert flags.dtype == bool and 0 < flags.sum() < 0.1 * len(pts)


def test_octomap_fixtures(tmp_path):
    d = need("octomap_fixtures")
    assert crmap.read_xyz(d / "scan.dat.bz2").shape == (88206, 3)
    (points, T, node_id), = crmap.read_scan_graph(d / "spherical_scan.graph")
    assert points.shape == (10201, 3) and T.shape == (4, 4) and T[0, 3] == 1.0
    need_octomap()  # the .bt files from here on
    m = crmap.import_bt(d / "geb079.bt", levels=16)
    assert m.voxel_size_m == pytest.approx(0.08) and m.levels == 16 and m.num_voxels > 100000
    stats = crmap.export_bt(m, tmp_path / "back.bt")
    assert stats["occupied"] + stats["free"] == m.num_voxels
    with pytest.raises(crmap.FormatError):
        crmap.import_bt(d / "spherical_scan.graph")


def test_carmen_logs_become_planar_rays():
    d = need("laser2d_carmen")
    scans = crmap.read_carmen(d / "intel-corrected.log.gz", no_return_at_m=81.0, max_range_m=40.0)
    assert len(scans) == 910
    s = scans[0]
    assert s["points_world"].shape == (180, 3) and np.all(s["points_world"][:, 2] == 0.0)
    m = crmap.Map(voxel_size_m=0.1)
    lidar = crmap.LidarModel(sigma_m=0.05, max_range_m=40.0)
    for s in scans[:20]:
        m.integrate_points(s["points_world"], np.array(s["origin_world"]), lidar, backend="cpu")
    assert m.num_voxels > 1000


def test_tum_depth_frames_integrate_with_the_kinect_model():
    d = need("rgbd_tum_fr2_pioneer")
    seq = crmap.TumSequence(d)
    assert len(seq) == 10
    depth = seq.depth_m(0)
    assert depth.shape == (480, 640) and depth.dtype == np.float32 and np.nanmax(depth) < 20
    kinect = crmap.StereoModel(focal_px=525, baseline_m=0.075, sigma_disparity_px=0.2, max_range_m=6.0, min_range_m=0.5)
    m = crmap.Map(voxel_size_m=0.1, prior_mean=0.1)
    s = m.integrate_depth_image(depth, seq.K, seq.T_world_camera(0), kinect, stride=4, backend="cpu")
    assert s.rays + s.points_skipped == 120 * 160 and s.voxel_updates > 0
    with pytest.raises(IndexError):
        seq.depth_m(10)


def test_middlebury_stereo_with_sgbm():
    d = need("stereo_middlebury/Adirondack")
    scene = crmap.MiddleburyScene(d)
    c = scene.calib
    assert (c.width, c.height, c.ndisp) == (718, 496, 73) and c.baseline_m == pytest.approx(0.176252)
    gt = scene.disparity_gt
    assert gt.shape == (496, 718) and np.isinf(gt).any()
    try:
        matched = crmap.match_stereo_sgbm(scene.left_path, scene.right_path, c.ndisp)
    except crmap.BackendError as e:
        pytest.skip(str(e))
    ok = np.isfinite(matched) & np.isfinite(gt) & (scene.mask_nonoccluded == 255)
    assert ok.mean() > 0.5 and np.median(np.abs(matched[ok] - gt[ok])) < 1.0  # sub-pixel matching
    m = crmap.Map(voxel_size_m=0.05, prior_mean=0.1)
    s = m.integrate_disparity_image(matched, c, np.eye(4), crmap.StereoModel(sigma_disparity_px=0.3, max_range_m=4.0,
                                                                             min_range_m=0.5), stride=4, backend="cpu")
    assert s.rays > 10000 and m.num_voxels > 1000
