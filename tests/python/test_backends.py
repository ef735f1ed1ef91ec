"""Backends from Python: the same maps from cpu and opencl, cpu at one ray per batch equal to
sequential, and a clear error for an unknown device."""
import numpy as np
import pytest

import crmap
from test_map_api import same, snapshot, wall_scan


def room_like_points(n=3000, seed=0):
    """Returns on the inside of a 6 × 4 × 2.5 m box around the origin, from one sensor pose."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    half = np.array([3.05, 2.05, 1.25])
    t = np.min(np.where(d != 0, half / np.abs(d), np.inf), axis=1)
    return d * t[:, None] + rng.normal(0, 0.02, size=(n, 1)) * d


def opencl_missing():
    """Why the opencl backend cannot run here (a build without OpenCL, CRMAP_WITH_OPENCL, or a machine
    without an OpenCL device), as the library says it, or None when it can."""
    try:
        crmap.Integrator(crmap.Map(), backend="opencl")
        return None
    except crmap.BackendError as e:
        return str(e)


def opencl_available():
    return opencl_missing() is None


def build(backend, batch, scans):
    m = crmap.Map()
    integ = crmap.Integrator(m, backend=backend, max_rays_per_batch=batch)
    for k, pts in enumerate(scans):
        integ.integrate_points(pts, np.array([0.1 * k, 0.0, 0.0]), crmap.LidarModel())
    return m


def test_cpu_one_ray_per_batch_is_sequential():
    scans = [room_like_points(400, seed=k) for k in range(3)]
    assert same(snapshot(build("sequential", 0, scans)), snapshot(build("cpu", 1, scans)))


@pytest.mark.skipif(not opencl_available(), reason=f"the opencl backend cannot run here: {opencl_missing()}")
@pytest.mark.parametrize("batch", [64, 0])
def test_opencl_equals_cpu(batch):
    scans = [room_like_points(3000, seed=k) for k in range(3)]
    assert same(snapshot(build("cpu", batch, scans)), snapshot(build("opencl", batch, scans)))


def test_integrator_reports_its_backend_and_errors():
    m = crmap.Map()
    assert crmap.Integrator(m, backend="cpu").backend == "cpu"
    with pytest.raises(crmap.ConfigError, match="backend"):
        crmap.Integrator(m, backend="tpu")
    # auto falls back to cpu and says why: the device asked for is not there or, where the opencl
    # backend cannot run at all, the reason it cannot.
    fallback = crmap.Integrator(m, backend="auto", opencl_device="no-such-device")
    missing = opencl_missing()
    assert fallback.backend == "cpu" and (missing or "no-such-device") in fallback.fallback_reason
    s = fallback.integrate_points(wall_scan(50), np.zeros(3), crmap.LidarModel())
    assert s.rays == 50 and s.voxels_touched > 0


def test_an_unknown_opencl_device_is_named():
    missing = opencl_missing()
    if missing is not None:
        pytest.skip(f"the opencl backend cannot run here: {missing}")
    with pytest.raises(crmap.BackendError, match="no-such-device"):
        crmap.Integrator(crmap.Map(), backend="opencl", opencl_device="no-such-device")


def test_device_memory_is_reported_beside_the_map():
    m = crmap.Map()
    integ = crmap.Integrator(m, backend="cpu")
    integ.integrate_points(room_like_points(500), np.zeros(3), crmap.LidarModel())
    assert integ.device_memory_bytes == 0
    if opencl_available():
        d = crmap.Map()
        cl = crmap.Integrator(d, backend="opencl")
        cl.integrate_points(room_like_points(500), np.zeros(3), crmap.LidarModel())
        assert cl.device_memory_bytes > 0  # at least the batch's buffers
