"""Every path the module takes may be a str, bytes or os.PathLike (pathlib), and names the file the OS
sees: bytes are the name itself (os.fsencode), not their repr."""
import os
import pathlib

import numpy as np
import pytest

import crmap

from conftest import data_dir, need_octomap


def small_map():
    m = crmap.Map(voxel_size_m=0.2)
    pts = np.array([[2.0, y, z] for y in np.linspace(-0.5, 0.5, 6) for z in np.linspace(-0.5, 0.5, 6)])
    m.integrate_points(pts, np.zeros(3), crmap.LidarModel())
    return m


def spellings(path):
    """The same path as str, bytes and pathlib.Path."""
    return [str(path), os.fsencode(path), pathlib.Path(path)]


@pytest.mark.parametrize("kind", ["str", "bytes", "pathlib"])
def test_save_and_load_take_str_bytes_and_pathlike(tmp_path, monkeypatch, kind):
    m = small_map()
    monkeypatch.chdir(tmp_path)
    rel = {"str": "x.vdb", "bytes": b"x.vdb", "pathlib": pathlib.Path("x.vdb")}[kind]
    m.save(rel)
    assert os.listdir(tmp_path) == ["x.vdb"]
    for p in spellings(tmp_path / "x.vdb"):
        assert crmap.Map.load(p).num_voxels == m.num_voxels > 0


def test_a_name_that_is_not_utf8_is_kept_byte_for_byte(tmp_path):
    m = small_map()
    name = os.fsencode(tmp_path) + b"/caf\xe9.vdb"  # Latin-1 é: not UTF-8
    m.save(name)
    assert os.listdir(os.fsencode(tmp_path)) == [b"caf\xe9.vdb"]
    # The str Python makes of that name (surrogate-escaped) names the same file.
    assert crmap.Map.load(os.fsdecode(name)).num_voxels == m.num_voxels
    # An error naming such a file still raises the library's error, the byte shown escaped.
    with pytest.raises(crmap.IoError, match=r"\\xe9"):
        crmap.Map.load(os.fsencode(tmp_path) + b"/missing\xe9.vdb")


@pytest.mark.parametrize("bad, error", [(3, TypeError), (None, TypeError), (["x.vdb"], TypeError),
                                        ("x\0.vdb", ValueError), (b"x\0.vdb", ValueError)])
def test_paths_that_are_not_paths_are_rejected(tmp_path, monkeypatch, bad, error):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(error):
        small_map().save(bad)
    with pytest.raises(error):
        crmap.Map.load(bad)
    with pytest.raises(error):
        crmap.read_pcd(bad)
    assert os.listdir(tmp_path) == []  # nothing written, in particular no file named 'x'


def test_bt_export_and_import_take_bytes_and_pathlib(tmp_path):
    need_octomap()
    m = small_map()
    for p in spellings(tmp_path / "m.bt"):
        s = crmap.export_bt(m, p)
        assert s["occupied"] + s["free"] > 0
        assert crmap.import_bt(p).num_voxels > 0
    assert os.listdir(tmp_path) == ["m.bt"]


def test_every_reader_and_writer_takes_bytes_and_pathlib(tmp_path):
    xyz = tmp_path / "p.xyz"
    xyz.write_text("1 2 3\n4 5 6\n")
    for p in spellings(xyz):
        assert crmap.read_xyz(p).tolist() == [[1, 2, 3], [4, 5, 6]]
    d = data_dir()
    pcd = d / "lidar3d_hku1" / "Scans" / "000000.pcd"
    calib = d / "stereo_middlebury" / "Adirondack" / "calib.txt"
    if not pcd.exists() or not calib.exists():
        pytest.skip(f"real data not found at {d}")
    clouds = [crmap.read_pcd(p) for p in spellings(pcd)]
    assert len(clouds[0]) > 1000 and all(np.array_equal(clouds[0], c) for c in clouds)
    focal = {crmap.StereoCalibration.read_middlebury(p).focal_px for p in spellings(calib)}
    assert len(focal) == 1 and focal.pop() > 100
    scene_widths = {crmap.MiddleburyScene(p).calib.width for p in spellings(calib.parent)}
    assert len(scene_widths) == 1
    # A data set's one input as bytes is a path, not a sequence of paths byte by byte.
    hku = d / "lidar3d_hku1"
    assert len({len(crmap.Dataset("hku", p)) for p in spellings(hku)} | {len(crmap.Dataset("hku", [os.fsencode(hku)]))}) == 1
