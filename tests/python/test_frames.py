"""Data sets as frames from Python (crmap.Dataset, crmap.SensorFrame, integrate_frame): a frame carries
what its reader knows, and integrates to the map the data set's own frontend call gives, bit for bit."""
import numpy as np
import pytest

import crmap
from conftest import data_dir
from test_map_api import same, snapshot


def test_dataset_formats_come_from_the_library():
    assert crmap.DATASET_FORMATS == ["hku", "pcd", "xyz", "ply", "graph", "carmen", "tum", "middlebury"]
    with pytest.raises(crmap.ConfigError, match="unknown data set format 'velodyne'"):
        crmap.Dataset("velodyne", ["x"])
    # A sensor model of the other kind is a TypeError naming both.
    with pytest.raises(TypeError, match="lidar: expected a crmap.LidarModel or None, got StereoModel"):
        crmap.Dataset("xyz", ["x"], lidar=crmap.StereoModel())
    with pytest.raises(TypeError, match="stereo: expected a crmap.StereoModel or None, got LidarModel"):
        crmap.Dataset("tum", ["x"], stereo=crmap.LidarModel())


def test_a_points_file_is_one_frame_seen_from_its_origin(tmp_path):
    xyz = tmp_path / "wall.xyz"
    pts = np.array([[3.0, y / 8.0, 0.5] for y in range(-8, 9)])
    xyz.write_text("".join(f"{x} {y} {z}\n" for x, y, z in pts))
    d = crmap.Dataset("xyz", xyz, origin_world=(0.0, 0.0, 0.5))
    assert len(d) == 1
    f = d[0]
    assert f.kind == "points" and f.source == str(xyz)
    np.testing.assert_array_equal(f.points_world, pts)  # multiples of 1/8 m: exact through float32
    np.testing.assert_array_equal(f.T_world_sensor[:3, 3], [0.0, 0.0, 0.5])
    with pytest.raises(IndexError):
        d[1]
    np.testing.assert_array_equal(d[-1].points_world, pts)  # negative indices count from the end
    with pytest.raises(IndexError):
        d[-2]
    for stride in (0, -3):  # refused when the data set is opened, not at its first frame
        with pytest.raises(crmap.ConfigError, match="image stride must be >= 1"):
            crmap.Dataset("xyz", xyz, stride=stride)
    a, b = crmap.Map(voxel_size_m=0.25), crmap.Map(voxel_size_m=0.25)
    a.integrate_frame(f)
    b.integrate_points(pts, (0.0, 0.0, 0.5), f.lidar)
    assert same(snapshot(a), snapshot(b))


def test_hku_frames_integrate_as_the_keyframes_world_points(hku_dir):
    d = crmap.Dataset("hku", hku_dir)
    f = d[0]
    assert f.kind == "points" and f.points_world.shape[1] == 3 and f.time_s > 1e9
    a, b = crmap.Map(voxel_size_m=0.4), crmap.Map(voxel_size_m=0.4)
    crmap.Integrator(a).integrate_frame(f)
    b.integrate_points(f.points_world, f.T_world_sensor[:3, 3], f.lidar)
    assert a.num_voxels > 1000 and same(snapshot(a), snapshot(b))


def test_tum_frames_are_depth_images_with_the_cameras_model():
    tum = data_dir() / "rgbd_tum_fr2_pioneer"
    if not tum.is_dir():
        pytest.skip(f"real data not found at {tum}")
    d = crmap.Dataset("tum", tum, stride=8)
    seq = crmap.TumSequence(tum)
    assert len(d) == len(seq)
    f = d[1]
    assert f.kind == "depth_image"
    np.testing.assert_array_equal(f.image, seq.depth_m(1))
    np.testing.assert_array_equal(f.T_world_sensor, seq.T_world_camera(1))
    a, b = crmap.Map(voxel_size_m=0.1), crmap.Map(voxel_size_m=0.1)
    a.integrate_frame(f)
    b.integrate_depth_image(seq.depth_m(1), seq.K, seq.T_world_camera(1), f.stereo, stride=8)
    assert a.num_voxels > 100 and same(snapshot(a), snapshot(b))
