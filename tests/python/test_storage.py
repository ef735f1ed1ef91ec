"""Compact storage from Python: the same API in float16 and log8, fewer bytes, close to float32."""
import numpy as np
import pytest

import crmap
from test_backends import room_like_points
from test_map_api import same, snapshot


def build(storage, backend="cpu"):
    m = crmap.Map(voxel_size_m=0.1, prior_mean=0.1, storage=storage)
    integ = crmap.Integrator(m, backend=backend)
    for k in range(3):
        integ.integrate_points(room_like_points(1500, seed=k), np.array([0.1 * k, 0.0, 0.0]), crmap.LidarModel())
    return m


# Per mode: the 99.9 % quantile of |mean - float32 mean| allowed (the compact storages' agreement targets) and the
# size of a histogram against float32's 200 bytes (50 levels: 100 bytes of float16 codes, 51 bytes of log8); the
# index, the mean cache and the lean tier's records stay the same.
@pytest.mark.parametrize("storage,mean_tol,memory_fraction", [("float16", 2e-3, 100 / 200), ("log8", 1e-2, 51 / 200)])
def test_compact_maps_behave_like_float32_ones(tmp_path, storage, mean_tol, memory_fraction):
    a, b = build("float32"), build(storage)
    assert b.storage == storage and a.storage == "float32"
    va, vb = a.voxels(), b.voxels()
    assert (va["index"] == vb["index"]).all()
    dm = np.abs(va["mean"] - vb["mean"])
    assert np.quantile(dm, 0.999) <= mean_tol
    ua, ub = a.memory_usage, b.memory_usage
    assert ub["belief_bytes"] <= memory_fraction * ua["belief_bytes"] + 4096  # whole 4 KiB pages
    for part in ("index_bytes", "cache_bytes", "compact_bytes"):
        assert ub[part] == ua[part], part
    assert b.memory_bytes < a.memory_bytes
    usage = b.memory_usage
    assert sum(usage.values()) == b.memory_bytes and usage["belief_bytes"] > 0 and usage["index_bytes"] > 0
    xyz = va["index"] * 0.1
    assert np.allclose(b.belief(xyz).sum(axis=1), 1.0, atol=1e-5)
    b.save(tmp_path / "m.vdb")
    back = crmap.Map.load(tmp_path / "m.vdb")
    assert back.storage == storage and same(snapshot(back), snapshot(b))
    assert same(snapshot(build(storage, "sequential")), snapshot(build(storage, "sequential")))


def test_unknown_storage_is_rejected():
    with pytest.raises(crmap.ConfigError):
        crmap.Map(storage="float8")
