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
    with pytest.raises(crmap.IoError, match="dir.vdb.tmp.* No such file or directory"):  # the reason, before any work
        mapped.save(tmp_path / "no" / "such" / "dir.vdb")
    assert not (tmp_path / "no").exists()


@pytest.mark.skipif(importlib.util.find_spec("pyopenvdb") is None, reason="python3-openvdb not installed")
def test_python3_openvdb_reads_mean_and_std(tmp_path, mapped):
    import pyopenvdb

    path = tmp_path / "map.vdb"
    mapped.save(path)
    # The grids are the statistics; the beliefs are in crmap's own section after them, which the
    # metadata names.
    names = [g.name for g in pyopenvdb.readAllGridMetadata(str(path))]
    assert sorted(names) == ["occupancy_mean", "occupancy_std"]
    assert "belief section" in pyopenvdb.readMetadata(str(path))["crmap_beliefs"]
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


# --- readers on hostile files (the C++ side: tests/cpp/test_hostile_inputs.cpp) ----------------


def pcd_wrapping(kind):
    """A PCD header whose 2^40 points of 2^24-byte records are 2^64 bytes: the product wraps to 0."""
    return (b"VERSION 0.7\nFIELDS x y z p q r\nSIZE 4 4 4 8 8 4\nTYPE F F F F F F\nCOUNT 1 1 1 1048575 1048575 1\n"
            b"WIDTH 1099511627776\nHEIGHT 1\nPOINTS 1099511627776\nDATA " + kind + b"\n" + bytes(72))


def test_readers_refuse_wrapped_sizes_and_size_claims(tmp_path):
    for kind in (b"binary", b"binary_compressed"):
        path = tmp_path / ("wrap_" + kind.decode() + ".pcd")
        path.write_bytes(pcd_wrapping(kind))
        with pytest.raises(crmap.FormatError, match="overflow 64 bits"):
            crmap.read_pcd(path)
    grid = tmp_path / "grid.pcd"
    grid.write_bytes(b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1099511627776\nHEIGHT 16777216\nDATA binary\n" + bytes(24))
    with pytest.raises(crmap.FormatError, match="WIDTH 1099511627776 x HEIGHT 16777216 overflows"):
        crmap.read_pcd(grid)
    pfm = tmp_path / "huge.pfm"
    pfm.write_bytes(b"Pf\n65536 65536\n-1.0\n" + bytes(16))
    with pytest.raises(crmap.FormatError, match="need 17179869184 bytes, the file has 16"):
        crmap.read_pfm(pfm)


def test_decompression_bombs_are_capacity_errors(tmp_path):
    import bz2
    import gzip

    bomb = tmp_path / "blank.xyz.bz2"
    bomb.write_bytes(bz2.compress(b" " * (16 << 20)))
    with pytest.raises(crmap.CapacityError, match="blank.xyz.bz2"):
        crmap.read_xyz(bomb)
    log = tmp_path / "blank.log.gz"
    log.write_bytes(gzip.compress(b"\n" * (16 << 20)))
    with pytest.raises(crmap.CapacityError, match="inflate to more than"):
        crmap.read_carmen(log)
    small = tmp_path / "small.xyz.gz"  # an honest file of the same kind is read
    small.write_bytes(gzip.compress(b"1 2 3\n4 5 6\n"))
    assert crmap.read_xyz(small).tolist() == [[1, 2, 3], [4, 5, 6]]


def test_a_directory_or_missing_file_names_the_path(tmp_path):
    d = tmp_path / "scan.pcd"
    d.mkdir()
    with pytest.raises(crmap.IoError, match="scan.pcd: is a directory, not a file"):
        crmap.read_pcd(d)
    with pytest.raises(crmap.IoError, match="nothing.png: cannot open for reading: No such file"):
        crmap.read_png(tmp_path / "nothing.png")


def test_a_bt_whose_root_holds_pruned_leaves_is_refused(tmp_path):
    # Eight leaves at depth 1, 2^45 voxels each: 2^48 in 61 bytes, past BtImportOptions' default cap.
    path = tmp_path / "root.bt"
    path.write_bytes(b"# Octomap OcTree binary file\nid OcTree\nsize 9\nres 0.1\ndata\n\x55\x55")
    try:
        crmap.import_bt(path)
    except crmap.BackendError:
        pytest.skip("built without OctoMap")
    except crmap.CapacityError as e:
        assert "expand to 281474976710656 voxels" in str(e) and "root.bt" in str(e)
    else:
        pytest.fail("a 2^48-voxel import was accepted")


def test_png_reader_agrees_with_pillow(tmp_path):
    """crmap.read_png (libpng) against Pillow, an independent decoder and encoder: images Pillow
    writes in every supported colour type at 8 and 16 bits, and the real data sets' PNGs."""
    Image = pytest.importorskip("PIL.Image")
    from conftest import data_dir

    rng = np.random.default_rng(5)
    for mode, shape in (("L", (7, 9)), ("LA", (7, 9, 2)), ("RGB", (7, 9, 3)), ("RGBA", (7, 9, 4))):
        px = rng.integers(0, 256, size=shape, dtype=np.uint8)
        path = tmp_path / f"{mode}.png"
        Image.fromarray(px, mode).save(path)
        got = crmap.read_png(path)
        assert got.dtype == np.uint8 and np.array_equal(got, px), mode
    px16 = rng.integers(0, 65536, size=(5, 11), dtype=np.uint16)
    Image.fromarray(px16, "I;16").save(tmp_path / "grey16.png")
    got = crmap.read_png(tmp_path / "grey16.png")
    assert got.dtype == np.uint16 and np.array_equal(got, px16)
    real = [data_dir() / "stereo_middlebury/Adirondack/im0.png", data_dir() / "stereo_middlebury/Adirondack/mask0nocc.png"]
    real += sorted((data_dir() / "rgbd_tum_fr2_pioneer/depth").glob("*.png"))[:2]
    real = [p for p in real if p.exists()]
    if not real:
        pytest.skip("real data not found")
    for p in real:
        want = np.asarray(Image.open(p))
        got = crmap.read_png(p)
        assert got.shape == want.shape and np.array_equal(got.astype(np.int64), want.astype(np.int64)), p.name
