"""Map files: bit-exact round trips, standard OpenVDB readers, and rejection of bad files."""
import importlib.util
import shutil
import subprocess

import numpy as np
import pytest

import crmap
from test_map_api import same, snapshot, wall_scan


@pytest.fixture
def mapped():
    m = crmap.Map(voxel_size_m=0.1, levels=16)
    for k in range(3):
        m.integrate_points(wall_scan(300, seed=k), np.zeros(3), crmap.LidarModel())
    return m


def test_round_trip_is_bit_exact(tmp_path, mapped):
    path = tmp_path / "map.vdb"
    mapped.save(path)  # os.PathLike accepted
    back = crmap.Map.load(str(path))
    assert back.levels == 16 and back.voxel_size_m == 0.1 and back.num_voxels == mapped.num_voxels
    assert same(snapshot(mapped), snapshot(back))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.vdb"]  # no temporary left behind


def test_truncated_corrupt_and_missing_files(tmp_path, mapped):
    good = tmp_path / "good.vdb"
    mapped.save(good)
    data = good.read_bytes()
    bad = tmp_path / "bad.vdb"
    for cut in (0, 10, len(data) // 2, len(data) - 1):
        bad.write_bytes(data[:cut])
        with pytest.raises(crmap.FormatError):
            crmap.Map.load(bad)
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0x10
    bad.write_bytes(bytes(flipped))
    with pytest.raises(crmap.FormatError, match="checksum"):
        crmap.Map.load(bad)
    bad.write_bytes(b"not a map at all")
    with pytest.raises(crmap.FormatError):
        crmap.Map.load(bad)
    with pytest.raises(crmap.IoError):
        crmap.Map.load(tmp_path / "missing.vdb")
    with pytest.raises(OSError):
        mapped.save(tmp_path / "no" / "such" / "dir.vdb")


@pytest.mark.skipif(importlib.util.find_spec("pyopenvdb") is None, reason="python3-openvdb not installed")
def test_python3_openvdb_reads_mean_and_std(tmp_path, mapped):
    import pyopenvdb

    path = tmp_path / "map.vdb"
    mapped.save(path)
    names = [g.name for g in pyopenvdb.readAllGridMetadata(str(path))]
    assert "occupancy_mean" in names and "occupancy_std" in names and "belief_015" in names
    mean = pyopenvdb.read(str(path), "occupancy_mean")
    sd = pyopenvdb.read(str(path), "occupancy_std")
    assert mean.activeVoxelCount() == mapped.num_voxels
    v = mapped.voxels()
    acc_m, acc_s = mean.getConstAccessor(), sd.getConstAccessor()
    for ijk, m, s in zip(v["index"][:500], v["mean"][:500], v["std"][:500]):
        assert acc_m.getValue(tuple(int(c) for c in ijk)) == pytest.approx(float(m), abs=0)
        assert acc_s.getValue(tuple(int(c) for c in ijk)) == pytest.approx(float(s), abs=0)
    assert mean.transform.voxelSize()[0] == pytest.approx(0.1)


@pytest.mark.skipif(shutil.which("vdb_print") is None, reason="libopenvdb-tools not installed")
def test_vdb_print_lists_the_grids(tmp_path, mapped):
    path = tmp_path / "map.vdb"
    mapped.save(path)
    out = subprocess.run(["vdb_print", "-l", str(path)], capture_output=True, text=True, check=True).stdout
    assert "occupancy_mean" in out and "occupancy_std" in out
