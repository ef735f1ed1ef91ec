"""Float16 storage from Python (issue 9): the same API, half the belief bytes, close to float32."""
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


def test_float16_maps_behave_like_float32_ones(tmp_path):
    a, b = build("float32"), build("float16")
    assert b.storage == "float16" and a.storage == "float32"
    va, vb = a.voxels(), b.voxels()
    assert (va["index"] == vb["index"]).all()
    dm = np.abs(va["mean"] - vb["mean"])
    assert np.quantile(dm, 0.999) <= 2e-3
    assert b.memory_bytes < 0.7 * a.memory_bytes  # beliefs halve; index, caches and the 64 K-voxel page stay
    xyz = va["index"] * 0.1
    assert np.allclose(b.belief(xyz).sum(axis=1), 1.0, atol=1e-5)
    b.save(tmp_path / "m.vdb")
    back = crmap.Map.load(tmp_path / "m.vdb")
    assert back.storage == "float16" and same(snapshot(back), snapshot(b))
    assert same(snapshot(build("float16", "sequential")), snapshot(build("float16", "sequential")))
    with pytest.raises(crmap.ConfigError):
        crmap.Map(storage="float8")
