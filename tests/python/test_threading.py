"""One crmap.Map shared by many Python threads (docs/threading.md): integrations hold the map alone,
queries and saves overlap each other and wait for integrations, so no thread ever sees, saves or
corrupts a half-done integration.

The truth is a serial run. Each writer thread owns a region 100 m from every other (no ray of one
region reaches another, and no OpenVDB leaf holds voxels of two), so the final map does not depend on
how the threads interleave: it must equal, bit for bit, the serial run of the same integrations.
Within a region a reader must see the state after a whole number of that region's integrations, and
nothing else."""
import hashlib
import os
import threading

import numpy as np
import pytest

import crmap

REGIONS = 6          # writer threads, one region each
STEPS = 5            # integrations per writer
REGION_SPACING = 100.0  # m between region centres; the sensor range is 8 m
LIDAR = crmap.LidarModel(sigma_m=0.05, max_range_m=8.0, spurious_rate=0.01)
VOXEL = 0.2


def scan(region, step, n_rays=300):
    """Rays from the region's centre to a noisy wall 4 m away, a different fan and wall for every step."""
    rng = np.random.default_rng(1000 * region + step)
    a = rng.uniform(-0.6, 0.6, size=(n_rays, 2))
    d = np.stack([np.cos(a[:, 0] + step), np.sin(a[:, 0] + step), np.tan(a[:, 1])], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origin = np.array([REGION_SPACING * region, 0.0, 1.0])
    r = 4.0 + rng.normal(0.0, 0.05, size=(n_rays, 1))
    return origin + d * r, origin


def backend_of(region):
    """Half the writers use a crmap.Integrator on the cpu backend, half Map.integrate_points."""
    return "integrator-cpu" if region % 2 else "map-sequential"


def integrate(m, integ, region, step):
    pts, origin = scan(region, step)
    if integ is not None:
        integ.integrate_points(pts, origin, LIDAR)
    else:
        m.integrate_points(pts, origin, LIDAR, backend="sequential")


def region_of(index):
    return np.rint(index[:, 0] * VOXEL / REGION_SPACING).astype(int)


def fingerprints(m):
    """Per region: a hash of its voxels (indices, mean, std, belief) in iteration order."""
    v = m.voxels(with_belief=True)
    assert len(v["index"]) == len(v["mean"]) == len(v["std"]) == len(v["belief"])
    reg = region_of(v["index"])
    out = {}
    for r in range(REGIONS):
        sel = reg == r
        h = hashlib.sha256()
        for k in ("index", "mean", "std", "belief"):
            h.update(np.ascontiguousarray(v[k][sel]).tobytes())
        out[r] = h.hexdigest()
    return out


@pytest.fixture(scope="module")
def serial():
    """The serial truth: for every region, the fingerprint after each number of its integrations, and
    the whole final map."""
    allowed = {r: [] for r in range(REGIONS)}
    for r in range(REGIONS):
        m = crmap.Map(voxel_size_m=VOXEL)
        integ = crmap.Integrator(m, backend="cpu") if backend_of(r) == "integrator-cpu" else None
        allowed[r].append(fingerprints(m)[r])
        for s in range(STEPS):
            integrate(m, integ, r, s)
            allowed[r].append(fingerprints(m)[r])
    final = crmap.Map(voxel_size_m=VOXEL)
    integs = {r: crmap.Integrator(final, backend="cpu") for r in range(REGIONS) if backend_of(r) == "integrator-cpu"}
    for r in range(REGIONS):
        for s in range(STEPS):
            integrate(final, integs.get(r), r, s)
    return allowed, final


def snapshot(m):
    v = m.voxels(with_belief=True)
    return {k: a.copy() for k, a in v.items()}


def run_threads(targets):
    errors = []

    def guard(fn):
        def run():
            try:
                fn()
            except BaseException as e:  # reported by the main thread
                errors.append(e)
        return run

    threads = [threading.Thread(target=guard(t)) for t in targets]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
        assert not t.is_alive(), "a thread did not finish: deadlock?"
    if errors:
        raise errors[0]


@pytest.mark.parametrize("repeat", range(3))
def test_writers_readers_and_savers_on_one_map_equal_the_serial_run(tmp_path, serial, repeat):
    allowed, final = serial
    m = crmap.Map(voxel_size_m=VOXEL)
    # Integrators are made on the main thread and used from the writers' threads.
    integs = {r: crmap.Integrator(m, backend="cpu") for r in range(REGIONS) if backend_of(r) == "integrator-cpu"}
    done = threading.Event()
    seen = {"reads": 0, "saves": 0}
    probes = np.array([[REGION_SPACING * r + x, 0.0, 1.0] for r in range(REGIONS) for x in (1.0, 3.9, 4.0, 6.0)])

    def writer(r):
        def run():
            for s in range(STEPS):
                integrate(m, integs.get(r), r, s)
        return run

    def check_whole_integrations(fp):
        for r in range(REGIONS):
            assert fp[r] in allowed[r], f"region {r} is not the state after a whole number of its integrations"

    def reader():
        last = 0
        while not done.is_set() or seen["reads"] == 0:
            check_whole_integrations(fingerprints(m))
            n = m.num_voxels
            assert n >= last  # integrations only add voxels
            last = n
            mean, sd, st = m.mean(probes), m.std(probes), m.state(probes)
            assert np.all((mean >= 0) & (mean <= 1)) and np.all(sd >= 0) and np.all(st <= crmap.OCCUPIED)
            seen["reads"] += 1

    def saver():
        k = 0
        while not done.is_set() or k == 0:
            path = tmp_path / f"snap{k}.vdb"
            m.save(path)
            check_whole_integrations(fingerprints(crmap.Map.load(path)))
            os.remove(path)
            k += 1
        seen["saves"] = k

    writers = [writer(r) for r in range(REGIONS)]

    def writers_then_done():
        try:
            run_threads(writers)
        finally:
            done.set()

    run_threads([writers_then_done, reader, saver])
    assert seen["reads"] > 0 and seen["saves"] > 0
    a, b = snapshot(m), snapshot(final)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert m.num_voxels == final.num_voxels > REGIONS * 100


def test_writers_on_the_same_voxels_keep_every_voxel():
    """Eight threads integrate different scans through the same space. The stored voxels (every voxel
    some ray crossed) do not depend on the order. CRM's beliefs do in general (each ray's factors
    come from the means the previous rays left); under the uniform prior these returns carry so
    little evidence that the order shows only as float rounding of products taken in another order,
    so there they are compared within 1e-4 (a factor's rounding is ~1e-7 per update, a few hundred
    updates per voxel at most)."""
    scans = [scan(0, s) for s in range(8)]
    ref = crmap.Map(voxel_size_m=VOXEL, prior_mean=0.5)
    for pts, o in scans:
        ref.integrate_points(pts, o, LIDAR, backend="sequential")
    for _ in range(3):
        m = crmap.Map(voxel_size_m=VOXEL, prior_mean=0.5)
        run_threads([lambda s=s: m.integrate_points(s[0], s[1], LIDAR, backend="sequential") for s in scans])
        a, b = m.voxels(), ref.voxels()
        assert m.num_voxels == ref.num_voxels > 1000
        assert np.array_equal(a["index"], b["index"])
        np.testing.assert_allclose(a["mean"], b["mean"], atol=1e-4)


def test_an_integration_that_fails_in_a_thread_releases_the_map():
    """A ConfigError raised under the exclusive lock (a non-finite origin) leaves the map usable by
    every other thread, and unchanged."""
    m = crmap.Map(voxel_size_m=VOXEL)
    pts, o = scan(0, 0)
    m.integrate_points(pts, o, LIDAR)
    before = snapshot(m)
    bad_origin = np.array([np.nan, 0.0, 0.0])

    def bad():
        with pytest.raises(crmap.ConfigError):
            m.integrate_points(pts, bad_origin, LIDAR)

    run_threads([bad] * 4)
    after = snapshot(m)
    assert all(np.array_equal(before[k], after[k]) for k in before)
    run_threads([lambda: m.integrate_points(pts, o, LIDAR)] * 2)
    assert m.num_voxels == len(before["index"])


@pytest.mark.parametrize("storage", ["float32", "float16", "log8"])
def test_concurrent_readers_see_what_a_lone_reader_sees(tmp_path, storage):
    """Queries, iteration and saves of one map overlap (shared lock, GIL released): each thread's
    results equal the single-threaded ones exactly, in every storage."""
    m = crmap.Map(voxel_size_m=VOXEL, storage=storage)
    for s in range(STEPS):
        pts, o = scan(0, s)
        m.integrate_points(pts, o, LIDAR)
    probes = np.random.default_rng(7).uniform([-5, -5, -1], [5, 5, 3], size=(2000, 3))
    want = {"mean": m.mean(probes), "std": m.std(probes), "belief": m.belief(probes), "state": m.state(probes)}
    want_voxels = snapshot(m)

    def reader(k):
        def run():
            for rep in range(3):
                got = {"mean": m.mean(probes), "std": m.std(probes), "belief": m.belief(probes), "state": m.state(probes)}
                assert all(np.array_equal(got[q], want[q]) for q in want)
                v = m.voxels(with_belief=True)
                assert all(np.array_equal(v[q], want_voxels[q]) for q in want_voxels)
                if rep == 0:  # a save writes every level's grid: once per thread
                    path = tmp_path / f"r{k}.vdb"
                    m.save(path)
                    assert np.array_equal(crmap.Map.load(path).belief(probes), want["belief"])
        return run

    run_threads([reader(k) for k in range(6)])


def test_one_integrator_shared_by_threads_equals_the_serial_run():
    """A crmap.Integrator keeps scratch arrays between calls; shared by three threads (each its own
    region) its calls are serialised by the map's lock, and the map equals the serial run."""
    regions = [1, 3, 5]  # integrator-cpu regions of the serial fixture's layout
    ref = crmap.Map(voxel_size_m=VOXEL)
    ref_integ = crmap.Integrator(ref, backend="cpu")
    for r in regions:
        for s in range(STEPS):
            integrate(ref, ref_integ, r, s)
    m = crmap.Map(voxel_size_m=VOXEL)
    integ = crmap.Integrator(m, backend="cpu")
    run_threads([lambda r=r: [integrate(m, integ, r, s) for s in range(STEPS)] for r in regions])
    a, b = snapshot(m), snapshot(ref)
    assert m.num_voxels == ref.num_voxels > 0 and all(np.array_equal(a[k], b[k]) for k in a)


def test_an_opencl_integrator_dropped_while_threads_read_its_map(monkeypatch):
    """An opencl integrator that keeps the map on its device (CRMAP_OPENCL_COPY_MAP, as on a discrete
    GPU) hands the map back when it goes, which writes the map, so it goes under the map's lock: dropped
    while other threads query the map, every query sees the whole integration, bit for bit as the cpu
    backend's map holds it, before and after."""
    monkeypatch.setenv("CRMAP_OPENCL_COPY_MAP", "1")  # read when the integrator is made
    m = crmap.Map(voxel_size_m=VOXEL)
    try:
        holder = [crmap.Integrator(m, backend="opencl")]
    except crmap.BackendError as e:
        pytest.skip(f"the opencl backend cannot run here: {e}")
    ref = crmap.Map(voxel_size_m=VOXEL)
    ref_integ = crmap.Integrator(ref, backend="cpu")
    for s in range(STEPS):
        integrate(m, holder[0], 0, s)
        integrate(ref, ref_integ, 0, s)
    probes = np.random.default_rng(11).uniform([-5, -5, -1], [5, 5, 3], size=(2000, 3))
    want_mean, want_belief = ref.mean(probes), ref.belief(probes)
    dropped = threading.Event()

    def reader():
        while True:
            last = dropped.is_set()
            assert np.array_equal(m.mean(probes), want_mean) and np.array_equal(m.belief(probes), want_belief)
            if last:
                return

    def dropper():
        holder.pop()  # the last reference: the integrator goes here, in this thread
        dropped.set()

    run_threads([reader] * 4 + [dropper])
    a, b = snapshot(m), snapshot(ref)
    assert m.num_voxels == ref.num_voxels > 0 and all(np.array_equal(a[k], b[k]) for k in a)
