"""The crmap tool: the demo's outputs (map, PNG slice, summary), `crmap info`, and real data."""
import json
import os
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest

import crmap
from conftest import data_dir, need_octomap, octomap_missing
from test_map_api import same, snapshot


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    length, kind = struct.unpack(">I4s", data[8:16])
    assert kind == b"IHDR" and length == 13
    w, h = struct.unpack(">II", data[16:24])
    assert zlib.crc32(data[12:29]) == struct.unpack(">I", data[29:33])[0]
    return w, h


def synthetic_sensor_path():
    """The demo's synthetic scan loop (apps/crmap/demo.cpp): 40 positions on an ellipse at z = 1.2 m."""
    a = 2 * np.pi * np.arange(40) / 40
    return np.stack([-0.5 + 3.0 * np.cos(a), 2.5 * np.sin(a)], axis=1)


def distance_to_polyline(p, path):
    a, b = path[:-1], path[1:]
    t = np.clip(np.einsum("ij,ij->i", p - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
    return np.min(np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1))


def check_slice_picture(png, summary, m):
    """The demo's slice PNG, decoded, against the layout its summary reports and the map itself."""
    pic = summary["slice"]
    img = crmap.read_png(png)
    assert png_size(png) == (pic["width_px"], pic["height_px"])
    assert img.shape == (pic["height_px"], pic["width_px"], 3) and img.dtype == np.uint8
    s = pic["pixels_per_voxel"]
    nx, ny = pic["voxels"]
    (x0, x1), (y0, y1) = pic["x_range_m"], pic["y_range_m"]
    assert s >= 3  # a voxel is several pixels
    # The room's interior is 9.9 × 7.9 m inside 0.3 m walls (sensors::Scene::box_room_with_pillar).
    assert 9.9 < x1 - x0 < 11.5 and 7.9 < y1 - y0 < 9.5
    assert (x1 - x0, y1 - y0) == pytest.approx((nx * 0.1, ny * 0.1), abs=1e-9)
    mean_panel, std_panel = pic["panels"]
    assert mean_panel["quantity"] == "mean occupancy" and std_panel["quantity"] == "std: raw histogram sigma"
    for p in pic["panels"]:
        assert p["rect_px"][2:] == [nx * s, ny * s]
    assert mean_panel["rect_px"][0] + nx * s <= std_panel["rect_px"][0]  # side by side, mean left
    assert pic["layer_z_m"] == pytest.approx(summary["slice_z_m"], abs=0.05)  # the 0.1 m layer holding it

    def pixel(panel, x, y):
        px, py, pw, ph = panel["rect_px"]
        return img[int(py + (y1 - y) / (y1 - y0) * ph), int(px + (x - x0) / (x1 - x0) * pw)].astype(int)

    # Voxel centres on a 0.5 m grid, away from the drawn path, markers and the scale bar (lower left)
    # and off the outermost ring, compared with the map's own mean and σ there.
    path = synthetic_sensor_path()
    probes = [(x, y) for x in np.arange(-5.0, 4.51, 0.5) for y in np.arange(-4.0, 4.01, 0.5)
              if distance_to_polyline(np.array([x, y]), path) > 0.4 and not (x < -2.5 and y < -3.0)]
    probes += [(0.0, -1.5), (0.0, -4.0), (-5.0, 0.0), (1.5, 0.0)]  # free, two walls, the pillar's inside
    pts = np.array([[x, y, pic["layer_z_m"]] for x, y in probes])
    mean, sd = m.mean(pts), m.std(pts)
    assert mean.min() < 0.1 and mean.max() > 0.9 and (sd >= 0.99 * m.prior_std).any()  # free, occupied, unseen
    for (x, y), mu in zip(probes, mean):
        grey = round(255 * (1 - min(max(mu, 0.0), 1.0)))
        assert np.abs(pixel(mean_panel, x, y) - grey).max() <= 1, (x, y, mu)

    if not pic["annotated"]:
        # Built without OpenCV: the plain two panels with nothing else.
        assert "without OpenCV" in pic["note"] and pic["sensor_path_points"] == 0
        assert mean_panel["colorbar_px"] is None and pic["sensor_path_rgb"] is None
        assert pic["width_px"] == 2 * nx * s + 8 and pic["height_px"] == ny * s
        return

    assert 1200 <= pic["width_px"] <= 1600
    # Colour bars: the mean's runs from white (0, free) to black (1, occupied), the std's over
    # viridis from its dark end #440154 (σ = 0) to its yellow end #fde725 (σ = the prior's).
    assert std_panel["range"] == pytest.approx([0.0, m.prior_std], rel=1e-6)
    assert mean_panel["range"] == [0.0, 1.0]

    def bar(panel):
        bx, by, bw, bh = panel["colorbar_px"]
        assert bw >= nx * s and bh >= 10
        return img[by + bh // 2, bx:bx + bw].astype(int)

    mean_bar, std_bar = bar(mean_panel), bar(std_panel)
    assert mean_bar[0].tolist() == [255, 255, 255] and mean_bar[-1].tolist() == [0, 0, 0]
    assert std_bar[0].tolist() == [68, 1, 84] and std_bar[-1].tolist() == [253, 231, 37]
    # Each bar is the legend of its panel: a voxel's colour is the bar's colour at its value. One
    # bar column spans 1/600 of the range, over which viridis changes by at most about 1 per channel;
    # 3 allows that and the rounding of both.
    for (x, y), mu, sigma in zip(probes, mean, sd):
        for panel, value, legend in ((mean_panel, mu / 1.0, mean_bar), (std_panel, sigma / m.prior_std, std_bar)):
            column = round(min(max(value, 0.0), 1.0) * (len(legend) - 1))
            assert np.abs(pixel(panel, x, y) - legend[column]).max() <= 3, (x, y, value)

    # The sensor path: a filled circle on the first position, a filled square on the last, the line
    # through the others, in both panels.
    assert pic["sensor_path_points"] == 40
    rgb = np.array(pic["sensor_path_rgb"])
    assert not (rgb[0] == rgb[1] == rgb[2])  # told apart from the mean's greys
    for panel in (mean_panel, std_panel):
        assert pixel(panel, *path[0]).tolist() == rgb.tolist()
        # The square (±4 px) has corners the circle (radius 5 px) and the line do not reach.
        px, py, pw, ph = panel["rect_px"]
        ex, ey = int(px + (path[-1][0] - x0) / (x1 - x0) * pw), int(py + (y1 - path[-1][1]) / (y1 - y0) * ph)
        for dx, dy in ((0, 0), (-4, -4), (4, -4), (-4, 4), (4, 4)):
            assert img[ey + dy, ex + dx].tolist() == rgb.tolist(), (dx, dy)
        for x, y in path[5::10]:
            px, py, pw, ph = panel["rect_px"]
            cx, cy = int(px + (x - x0) / (x1 - x0) * pw), int(py + (y1 - y) / (y1 - y0) * ph)
            near = img[cy - 1:cy + 2, cx - 1:cx + 2].reshape(-1, 3).astype(int)
            assert np.abs(near - rgb).max(axis=1).min() <= 10, (x, y)


def test_demo_on_the_synthetic_room(tmp_path, crmap_tool):
    out = subprocess.run(
        [str(crmap_tool), "demo", "--synthetic", "--out", str(tmp_path), "--voxel-size", "0.1"],
        capture_output=True, text=True, check=True,
    ).stdout
    assert "summary" in out and "rays/s" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["data"] == "synthetic" and summary["frames"] == 40 and summary["rays"] == 40 * 720 * 32
    m = crmap.Map.load(tmp_path / "synthetic_map.vdb")
    assert m.num_voxels == summary["voxels"] > 100000
    # The analytic room (sensors::Scene::box_room_with_pillar): the pillar's face, two walls and the
    # floor are occupied, open floor space is free, the pillar's inside and beyond the walls unknown.
    probes = np.array([[1.2, 0.2, 1.0], [0.0, -4.0, 1.2], [-5.0, 0.0, 1.2], [0.0, 0.0, -0.1],
                       [0.0, -1.5, 1.2], [1.5, 0.0, 1.2], [7.0, 0.0, 1.0]])
    O, F, U = crmap.OCCUPIED, crmap.FREE, crmap.UNKNOWN
    assert m.state(probes).tolist() == [O, O, O, O, F, U, U]
    check_slice_picture(tmp_path / "synthetic_map_slice.png", summary, m)
    # The output folder is made with its parents before the mapping; an empty one is refused.
    nested = tmp_path / "a" / "b"
    subprocess.run([str(crmap_tool), "demo", "--synthetic", "--out", str(nested), "--voxel-size", "0.4"],
                   capture_output=True, text=True, check=True)
    assert (nested / "synthetic_map.vdb").exists() and (nested / "summary.json").exists()
    r = subprocess.run([str(crmap_tool), "demo", "--synthetic", "--out", ""], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 1 and "out_dir is empty" in r.stderr, r.stderr

    info = subprocess.run([str(crmap_tool), "info", str(tmp_path / "synthetic_map.vdb")],
                          capture_output=True, text=True, check=True).stdout
    assert f"{summary['voxels']} stored" in info
    # The prior the map was made with, not the option's 0 that stands for "from the mean free path".
    assert f"prior        mean {m.prior_mean:.4g}, from a mean free path of 2 m" in info
    assert "float32, lean tier at tolerance 0.03" in info


def test_tool_reports_bad_files_without_crashing(tmp_path, crmap_tool):
    bad = tmp_path / "bad.vdb"
    bad.write_bytes(b"\0" * 100)
    r = subprocess.run([str(crmap_tool), "info", str(bad)], capture_output=True, text=True)
    assert r.returncode == 1 and "trailer" in r.stderr


def read_pcd_xyz(path):
    """An independent minimal PCD reader (binary, float32 x y z intensity) for the HKU keyframes."""
    data = path.read_bytes()
    header_end = data.index(b"DATA binary\n") + len(b"DATA binary\n")
    header = data[:header_end].decode()
    n = int(next(l.split()[1] for l in header.splitlines() if l.startswith("POINTS")))
    return np.frombuffer(data[header_end:header_end + 16 * n], dtype="<f4").reshape(n, 4)[:, :3]


def test_real_keyframes_integrate_in_the_body_frame(hku_dir):
    poses = np.loadtxt(hku_dir / "optimized_poses.txt").reshape(-1, 3, 4)
    m = crmap.Map(voxel_size_m=0.2)
    lidar = crmap.LidarModel(sigma_m=0.03, max_range_m=30.0)
    extrinsic = np.array([0.04165, 0.02326, -0.0284])  # LiDAR in the IMU/body frame
    total = 0
    for i in range(3):
        pts = read_pcd_xyz(hku_dir / "Scans" / f"{i:06d}.pcd")
        T = np.eye(4)
        T[:3, :] = poses[i]
        T_world_lidar = T.copy()
        T_world_lidar[:3, 3] = T[:3, :3] @ extrinsic + T[:3, 3]
        s = m.integrate_scan(pts - extrinsic, T_world_lidar, lidar)
        assert s.rays + s.points_skipped == len(pts)
        total += s.rays
    assert m.num_voxels > 10000
    v = m.voxels()
    assert (v["std"] < 0.9 * m.prior_std).any()


def test_bench_and_divergence_smoke(tmp_path, crmap_tool, hku_dir):
    """A tiny run of each: every backend and OctoMap produce figures; batches of one ray are exact."""
    data = str(hku_dir.parent)
    out = tmp_path / "bench.json"
    subprocess.run([str(crmap_tool), "bench", "--data", data, "--keyframes", "2", "--voxel-sizes", "0.3",
                    "--json", str(out), "--markdown", str(tmp_path / "bench.md")], check=True, capture_output=True)
    runs = {r["backend"]: r for r in json.loads(out.read_text())["runs"]}
    assert set(runs) == {"sequential", "cpu", "opencl", "octomap"}
    for name in ("sequential", "cpu"):
        assert runs[name]["ok"] and runs[name]["rays_per_s"] > 0 and runs[name]["stored_voxels"] > 0
    assert runs["sequential"]["voxel_updates"] == runs["cpu"]["voxel_updates"]
    assert "| 0.3 m | cpu |" in (tmp_path / "bench.md").read_text()
    div = tmp_path / "div.json"
    subprocess.run([str(crmap_tool), "divergence", "--data", data, "--keyframes", "2", "--voxel-size", "0.3",
                    "--batches", "1", "256", "0", "--json", str(div)], check=True, capture_output=True)
    batches = json.loads(div.read_text())["batches"]
    # Batch sizes where the order can matter are measured in both orders.
    assert [(b["rays_per_batch"], b["batch_order"]) for b in batches] == [
        ("1", "either"), ("256", "interleaved"), ("256", "input"), ("whole keyframe", "either")]
    assert batches[0]["max_abs_dmean"] == 0.0 and batches[0]["state_differs_fraction"] == 0.0
    assert batches[-1]["max_abs_dmean"] > 0.0
    # The OctoMap peer: a run that says why it did not run in a build without it.
    octo = runs["octomap"]
    if not octo["ok"] and "built without OctoMap" in octo["note"]:
        pytest.skip(f"the octomap bench run: {octo['note']}")
    assert octo["ok"] and octo["rays_per_s"] > 0 and octo["stored_voxels"] > 0


def test_bench_repeats_report_every_run_and_ratios_to_float32(tmp_path, crmap_tool, hku_dir):
    out = tmp_path / "bench.json"
    args = [str(crmap_tool), "bench", "--data", str(hku_dir.parent), "--keyframes", "2", "--voxel-sizes", "0.3",
            "--backends", "cpu", "--storages", "float32", "log8", "--tolerances", "0", "--repeats", "2"]
    md = tmp_path / "bench.md"
    subprocess.run(args + ["--json", str(out), "--markdown", str(md)], check=True, capture_output=True)
    j = json.loads(out.read_text())
    assert j["repeats"] == 2
    runs = {r["storage"]: r for r in j["runs"]}
    for r in runs.values():
        assert len(r["seconds_each_repeat"]) == 2 and r["seconds"] in r["seconds_each_repeat"]
    assert runs["float32"]["ratio_to_exact_float32"] == 1.0 and runs["log8"]["ratio_to_exact_float32"] > 0
    # The stage table: one row per CRM run, each stage the JSON's (rounded to 0.01 s), "other" never
    # negative, the total the first run's time.
    stages = md.read_text().split("Where the time goes")[1].split("\n\n")[1].splitlines()[2:]
    assert len(stages) == 2
    for row in stages:
        cells = [c.strip() for c in row.strip("|").split("|")]
        storage, figures = cells[2], [float(c) for c in cells[4:]]
        assert figures[-1] == pytest.approx(runs[storage]["seconds_each_repeat"][0], abs=0.006)
        names = ["traverse_s", "allocate_s", "bucket_s", "ray_pass_s", "belief_pass_s"]
        for k, stage in enumerate(names):
            assert figures[k] == pytest.approx(runs[storage]["stages"][stage], abs=0.006), stage
        assert figures[5] >= 0.0
        assert sum(runs[storage]["stages"].values()) <= runs[storage]["seconds_each_repeat"][0] + 1e-9
    bad = subprocess.run(args[:-1] + ["0"], capture_output=True, text=True)
    assert bad.returncode == 1 and "repeats" in bad.stderr


def test_bench_reports_the_speed_of_the_first_keyframes_from_the_same_runs(tmp_path, crmap_tool, hku_dir):
    """Each run's speed over its first N keyframes: their rays (those of a run of only N keyframes) over
    their time, a median over the repeats, and its ratio to OctoMap's over the same keyframes."""
    def bench(keyframes, *extra):
        out, md = tmp_path / f"bench{keyframes}.json", tmp_path / f"bench{keyframes}.md"
        subprocess.run([str(crmap_tool), "bench", "--data", str(hku_dir.parent), "--keyframes", str(keyframes),
                        "--voxel-sizes", "0.3", "--backends", "cpu", "octomap", "--tolerances", "0.03",
                        "--json", str(out), "--markdown", str(md), *extra], check=True, capture_output=True)
        return {r["backend"]: r for r in json.loads(out.read_text())["runs"]}, md.read_text()
    runs, md = bench(3, "--early-keyframes", "2", "--repeats", "2")
    only_two, _ = bench(2)
    cpu = runs["cpu"]
    assert cpu["early_keyframes"] == 2 and cpu["early_rays"] == only_two["cpu"]["rays"] < cpu["rays"]
    assert 0 < cpu["early_rays_per_s"]
    assert "The first 2 keyframes" in md and "| 0.3 m | cpu | float32 | 0.03 |" in md.split("The first 2 keyframes")[1]
    octo = runs["octomap"]
    if not octo["ok"]:
        pytest.skip(f"the octomap bench run: {octo['note']}")
    assert octo["early_rays"] == cpu["early_rays"]
    assert cpu["early_ratio_to_octomap"] == pytest.approx(cpu["early_rays_per_s"] / octo["early_rays_per_s"], rel=1e-9)
    # Not reported where the run has no more keyframes than that: every keyframe is already the whole run.
    _, md_all = bench(2, "--early-keyframes", "2")
    assert "The first" not in md_all


def test_bench_reports_the_peak_resident_memory_of_each_run(tmp_path, crmap_tool, hku_dir):
    """Each run's peak resident memory is measured from a reset kernel peak: it holds at least the map the
    run leaves resident, and the ratio to OctoMap is the ratio of the two peaks."""
    if not os.access("/proc/self/clear_refs", os.W_OK):
        pytest.skip("this kernel does not let a process reset its peak resident memory")
    out, md = tmp_path / "bench.json", tmp_path / "bench.md"
    subprocess.run([str(crmap_tool), "bench", "--data", str(hku_dir.parent), "--keyframes", "3", "--voxel-sizes", "0.2",
                    "--backends", "cpu", "octomap", "--tolerances", "0", "0.03", "--json", str(out), "--markdown", str(md)],
                   check=True, capture_output=True)
    j = json.loads(out.read_text())
    runs = [r for r in j["runs"] if r["ok"]]
    octo = [r for r in runs if r["backend"] == "octomap"]
    for r in runs:
        # Each map was resident at its run's peak (crmap's is kept after it, OctoMap's tree lives to the
        # run's end): the kernel's count holds at least half the bytes the map counts itself (OpenVDB
        # counts its index from its nodes' sizes, a little above what they occupy).
        assert r["peak_rss_added_bytes"] >= 0.5 * r["map_bytes"], r["backend"]
        if r["backend"] == "cpu":
            if octo:
                assert r["peak_rss_ratio_to_octomap"] == pytest.approx(r["peak_rss_added_bytes"] / octo[0]["peak_rss_added_bytes"])
        assert j["process_peak_rss_bytes"] >= r["peak_rss_added_bytes"]
    assert "peak resident memory added" in md.read_text()


def test_stereo_experiment_reports_raw_and_scaled_std(tmp_path, crmap_tool):
    """crmap experiment stereo: CRM's σ scaled by 0.5/σ_prior (crm.md §5) changes only the inconsistency, and
    lowers it; CRM's error is far below the one-scan log-odds map's."""
    need_octomap()
    if not (data_dir() / "stereo_middlebury").is_dir():
        pytest.skip("the Middlebury scenes are not in the data folder")
    out = tmp_path / "stereo.json"
    r = subprocess.run([str(crmap_tool), "experiment", "stereo", "--data", str(data_dir()), "--json", str(out)],
                       capture_output=True, text=True)
    if r.returncode != 0 and "OpenCV" in r.stderr:
        pytest.skip(f"the stereo experiment needs OpenCV's SGBM: {r.stderr.strip()}")
    assert r.returncode == 0, r.stderr
    scenes = json.loads(out.read_text())
    assert set(scenes) == {"Adirondack", "Motorcycle", "Piano"}
    for name, s in scenes.items():
        assert s["crm_std_scale"] > 1.0  # every prior's σ is below a Bernoulli's 0.5
        for raw, scaled in (("crm", "crm_scaled"), ("crm_vs_blocked_share", "crm_scaled_vs_blocked_share")):
            assert s[scaled]["voxels"] == s[raw]["voxels"] and s[scaled]["mae"] == s[raw]["mae"], name
            assert s[scaled]["pearson_abs_error_std"] == pytest.approx(s[raw]["pearson_abs_error_std"], abs=1e-9), name
            assert s[scaled]["ic1"] < s[raw]["ic1"], name
        assert s["crm"]["mae"] < 0.5 * s["octomap"]["mae"], name


FILE_PEAK_PROBE = """
import sys
import crmap
def kib(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1])
def peak_added(action):
    open("/proc/self/clear_refs", "w").write("5")
    before = kib("VmRSS")
    result = action()
    return result, (kib("VmHWM") - before) * 1024
m, load_peak = peak_added(lambda: crmap.Map.load(sys.argv[1]))
_, save_peak = peak_added(lambda: m.save(sys.argv[2]))
print(m.memory_bytes, load_peak, save_peak)
"""


def test_saving_and_loading_a_sparse_map_hold_little_beyond_it(tmp_path, crmap_tool):
    """A planar map (the Intel log: one voxel layer in each 8-voxel-deep OpenVDB leaf) saved and read back:
    an OpenVDB leaf is dense, so when the file held a grid per channel (mean, std, 50 masses, the records'
    ten fields) saving and loading each took about 30 times the map. The beliefs now stream through the
    file's belief section, and only the two statistics grids are built."""
    if not os.access("/proc/self/clear_refs", os.W_OK):
        pytest.skip("this kernel does not let a process reset its peak resident memory")
    log = data_dir() / "laser2d_carmen" / "intel-corrected.log.gz"
    if not log.exists():
        pytest.skip(f"{log} not found")
    path = tmp_path / "intel.vdb"
    subprocess.run([str(crmap_tool), "map", "--format", "carmen", str(log), "--out", str(path)], check=True,
                   capture_output=True)
    out = subprocess.run([sys.executable, "-c", FILE_PEAK_PROBE, str(path), str(tmp_path / "again.vdb")], check=True,
                         capture_output=True, text=True).stdout.split()
    map_bytes, load_peak, save_peak = (int(x) for x in out)
    # Loading holds the map, the two grids and one chunk: 2.1x measured; saving holds the two grids and
    # one chunk: 0.05x (the loader's freed heap may serve it, so only the bound is asserted).
    assert 0 < load_peak < 4 * map_bytes, (map_bytes, load_peak)
    assert save_peak < map_bytes, (map_bytes, save_peak)
    assert crmap.Map.load(tmp_path / "again.vdb").num_voxels == crmap.Map.load(path).num_voxels


def test_map_command_formats_and_bad_input(tmp_path, crmap_tool, hku_dir):
    data = hku_dir.parent
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"voxel_size_m": 0.3, "max_frames": 3}))
    for fmt, inp in [("hku", data / "lidar3d_hku1"), ("graph", data / "octomap_fixtures" / "spherical_scan.graph"),
                     ("carmen", data / "laser2d_carmen" / "intel-corrected.log.gz"), ("tum", data / "rgbd_tum_fr2_pioneer")]:
        out = tmp_path / f"{fmt}.vdb"
        subprocess.run([str(crmap_tool), "map", "--format", fmt, str(inp), "--config", str(cfg), "--out", str(out)],
                       check=True, capture_output=True)
        m = crmap.Map.load(out)
        assert m.voxel_size_m == pytest.approx(0.3) and m.num_voxels > 100, fmt
    defaults = json.loads(subprocess.run([str(crmap_tool), "map", "--print-config"], check=True, capture_output=True,
                                         text=True).stdout)
    assert defaults["lidar"]["sigma_m"] == 0.03 and defaults["tum"]["focal_px"] == 525.0
    # A malformed input: a clear message, exit 1, and no map written.
    bad = tmp_path / "bad.pcd"
    bad.write_text("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nPOINTS 2\nDATA ascii\n1 2 3\n")
    out = tmp_path / "bad.vdb"
    r = subprocess.run([str(crmap_tool), "map", "--format", "pcd", str(bad), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 1 and "bad.pcd:8" in r.stderr and not out.exists()
    cfg.write_text(json.dumps({"voxel_size": 0.3}))
    r = subprocess.run([str(crmap_tool), "map", "--format", "hku", str(data / "lidar3d_hku1"), "--config", str(cfg),
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 1 and "unknown setting 'voxel_size'" in r.stderr and not out.exists()


def run_map(tool, fmt, inputs, out, *extra, config=None):
    cmd = [str(tool), "map", "--format", fmt, *map(str, inputs), "--out", str(out), *extra]
    if config is not None:
        cmd += ["--config", str(config)]
    return subprocess.run(cmd, capture_output=True, text=True)


def wall_xyz(path, n=50):
    """n points on a wall 3 m ahead of the origin."""
    ys = np.linspace(-1.0, 1.0, n)
    path.write_text("".join(f"3.0 {y:.3f} 0.5\n" for y in ys))
    return path


@pytest.mark.parametrize("settings, message", [
    ({"lidar": {"sigma": 0.1}}, "unknown setting 'lidar.sigma'"),
    ({"tum": {"stride": 2, "extra": {"deeper": 1}}}, "unknown setting 'tum.extra'"),
    ({"lidar": 5}, "setting 'lidar' must be an object"),
    ({"levels": None}, "setting 'levels' is null"),
    ({"levels": 2.5}, "'levels' must be an integer in [2, 256], got 2.5"),
    ({"levels": 1e10}, "'levels' must be an integer in [2, 256], got 10000000000.0"),
    ({"levels": 300}, "'levels' must be an integer in [2, 256], got 300"),
    ({"levels": 18446744073709551615}, "'levels' must be an integer in [2, 256], got 18446744073709551615"),
    ({"levels": True}, "'levels' must be an integer"),
    ({"max_frames": -1}, "'max_frames' must be an integer in [0, 2147483647], got -1"),
    ({"voxel_size_m": True}, "'voxel_size_m' must be a number, got true"),
    ({"voxel_size_m": "0.1"}, "'voxel_size_m' must be a number, got \"0.1\""),
    ({"veiling_filter": 1}, "'veiling_filter' must be true or false, got 1"),
    ({"xyz": {"origin": [0, 0]}}, "'xyz.origin' must be 3 numbers, got [0,0]"),
    ({"xyz": {"origin": [0, 0, False]}}, "'xyz.origin' must be 3 numbers"),
    ({"storage": "float8"}, "storage: must be 'float32', 'float16' or 'log8', got 'float8'"),
    ({"max_voxels": -1}, "'max_voxels' must be a whole number >= 0"),
    ({"voxel_size_m": 0.001, "max_voxels": 1000}, "voxel budget exceeded: max_voxels = 1000"),
])
def test_map_config_errors_name_the_full_key_and_write_nothing(tmp_path, crmap_tool, settings, message):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps(settings))
    out = tmp_path / "out.vdb"
    r = run_map(crmap_tool, "xyz", [wall_xyz(tmp_path / "w.xyz")], out, config=cfg)
    assert r.returncode == 1 and message in r.stderr, r.stderr
    assert not out.exists()


def test_map_config_integral_numbers_are_integers(tmp_path, crmap_tool):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"levels": 3.0, "voxel_size_m": 1, "xyz": {"origin": [0, 0, 0.5]}}))
    out = tmp_path / "out.vdb"
    r = run_map(crmap_tool, "xyz", [wall_xyz(tmp_path / "w.xyz")], out, config=cfg)
    assert r.returncode == 0, r.stderr
    m = crmap.Map.load(out)
    assert m.levels == 3 and m.voxel_size_m == 1.0 and m.num_voxels >= 3  # the wall 3 m away, 1 m voxels
    # The map's storage, tier and prior are settings too.
    cfg.write_text(json.dumps({"storage": "log8", "compact_tolerance": 0, "prior_free_path_m": 0.5, "max_voxels": 10**6}))
    r = run_map(crmap_tool, "xyz", [wall_xyz(tmp_path / "w.xyz")], out, config=cfg)
    assert r.returncode == 0, r.stderr
    m = crmap.Map.load(out)
    assert m.storage == "log8" and m.compact_tolerance == 0 and m.prior_free_path_m == 0.5


def test_census_counts_every_factor_and_voxel_once(tmp_path, crmap_tool, hku_dir):
    """The factor census of two keyframes: its kinds add up to the factors the benchmark's exact cpu run
    applies to the same keyframes, and its voxels to the voxels that map stores."""
    data = str(hku_dir.parent)
    out = tmp_path / "census.json"
    r = subprocess.run([str(crmap_tool), "census", "--data", data, "--keyframes", "2", "--voxel-size", "0.3",
                        "--json", str(out)], check=True, capture_output=True, text=True)
    c = json.loads(out.read_text())
    assert c["keyframes"] == 2 and c["tolerance"] == crmap.Map().compact_tolerance
    assert c["identities"] + c["passes"] + c["partial_passes"] + c["stops"] + c["others"] == c["factors"]
    # The per-voxel counts against the per-factor ones, kept apart by the census: every factor that is not
    # simple lands in one voxel's count (the last bin holds nine or more).
    vw = c["voxels_with"]
    assert len(vw) == 10 and 0 < vw[0] < c["voxels"]
    not_simple = c["partial_passes"] + c["stops"] + c["others"]
    counted = sum(k * vw[k] for k in range(1, 10))
    assert counted == not_simple if vw[9] == 0 else counted <= not_simple
    assert c["partial_passes"] > 0 and c["stops"] > 0 and c["passes"] > 0
    assert "| factors that are not simple |" in r.stdout
    bench = tmp_path / "bench.json"
    subprocess.run([str(crmap_tool), "bench", "--data", data, "--keyframes", "2", "--voxel-sizes", "0.3", "--backends", "cpu",
                    "--tolerances", "0", "--json", str(bench)], check=True, capture_output=True)
    run = json.loads(bench.read_text())["runs"][0]
    assert run["voxel_updates"] == c["factors"] and run["stored_voxels"] == c["voxels"]


@pytest.mark.parametrize("args", [
    ["census", "--keyframes", "-1"],
    ["exchange-sim", "--max-scans", "-3"],
    ["exchange-sim", "--seed", "-1"],
    ["exchange-sim", "--payload-bytes", " -56"],
    ["bench", "--max-rays-per-batch", "-1"],
    ["divergence", "--batches", "1", "-2"],
    ["demo", "--synthetic", "--keyframes", "-2"],
    ["eval", "--seed", "-1"],
    ["exchange-relay", "--to", "127.0.0.1:9", "--repeats", "-1"],
    ["exchange-relay", "--to", "127.0.0.1:9", "--max-queue-packets", "-1"],
    ["exchange-relay", "--to", "127.0.0.1:9", "--max-queue-bytes", "-1"],
])
def test_negative_counts_are_rejected_before_anything_runs(tmp_path, crmap_tool, args):
    r = subprocess.run([str(crmap_tool), *args], capture_output=True, text=True, cwd=tmp_path, timeout=60)
    flag = next(a for a in args if a.startswith("--") and a not in ("--to", "--synthetic"))
    assert r.returncode != 0 and f"{flag}: must not be negative" in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, message", [
    (["eval", "real", "--voxel-size", "0.2"], "crmap eval real does not take --voxel-size"),
    (["eval", "real", "--sweep-sigmas", "1"], "crmap eval real does not take --sweep-sigmas"),
    (["eval", "real", "--sets", "tum", "lidar"], "unknown data set 'lidar'"),
    (["eval", "default", "--sets", "tum"], "crmap eval default does not take --sets"),
    (["eval", "lidar", "--sweep-sigmas", "1", "2"], "crmap eval lidar does not take --sweep-sigmas"),
    (["eval", "sweep", "--data", "."], "crmap eval sweep does not take --data"),
])
def test_eval_refuses_options_its_scenario_does_not_take_before_anything_runs(tmp_path, crmap_tool, args, message):
    r = subprocess.run([str(crmap_tool), *args, "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and message in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []  # no output folder made


def test_an_input_without_rays_is_an_error_naming_it_unless_allowed(tmp_path, crmap_tool):
    good = wall_xyz(tmp_path / "good.xyz")
    empty = tmp_path / "empty.xyz"
    empty.write_text("")
    nans = tmp_path / "nans.xyz"
    nans.write_text("nan nan nan\nnan 1 2\n")
    pcd = tmp_path / "empty.pcd"
    pcd.write_text("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 1\n"
                   "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 0\nDATA ascii\n")
    out = tmp_path / "out.vdb"
    for fmt, inputs, message in [
        ("xyz", [empty], "empty.xyz: no rays to integrate (the file holds no points)"),
        ("xyz", [good, empty], "empty.xyz: no rays to integrate"),  # one empty file among good ones
        ("xyz", [nans], "nans.xyz: no rays to integrate (none of its 2 points is finite"),
        ("pcd", [pcd], "empty.pcd: no rays to integrate (the file holds no points)"),
    ]:
        r = run_map(crmap_tool, fmt, inputs, out)
        assert r.returncode == 1 and message in r.stderr and "--allow-empty" in r.stderr, r.stderr
        assert not out.exists()
    # Asked for explicitly: the empty map is written.
    r = run_map(crmap_tool, "xyz", [good, empty], out, "--allow-empty")
    assert r.returncode == 0, r.stderr
    assert crmap.Map.load(out).num_voxels > 0
    out.unlink()
    r = run_map(crmap_tool, "xyz", [empty], out, "--allow-empty")
    assert r.returncode == 0 and crmap.Map.load(out).num_voxels == 0
    # A .bt tree without voxels likewise.
    need_octomap()
    bt = tmp_path / "empty.bt"
    crmap.export_bt(crmap.Map(), bt)
    out.unlink()
    r = run_map(crmap_tool, "bt", [bt], out)
    assert r.returncode == 1 and "empty.bt: the tree holds no voxels" in r.stderr and not out.exists()
    # A tree sets its own voxel size and beliefs: a config that changes them is refused, not ignored.
    cfg = tmp_path / "bt.json"
    cfg.write_text('{"voxel_size_m": 0.5}')
    r = run_map(crmap_tool, "bt", [bt], out, "--allow-empty", config=cfg)
    assert r.returncode == 1 and "voxel_size_m does not apply to an OctoMap tree" in r.stderr and not out.exists()


def test_folders_and_files_given_for_each_other_are_named(tmp_path, crmap_tool):
    folder = tmp_path / "folder"
    folder.mkdir()
    xyz = wall_xyz(tmp_path / "w.xyz")
    out = tmp_path / "out.vdb"
    for fmt, inputs, extra, message in [
        ("xyz", [folder], [], f"{folder}: is a folder; format xyz reads a file"),
        ("pcd", [xyz, folder], [], f"{folder}: is a folder; format pcd reads a file"),
        ("carmen", [folder], [], f"{folder}: is a folder; format carmen reads a file"),
        ("graph", [folder], [], f"{folder}: is a folder; format graph reads a file"),
        ("bt", [folder], [], f"{folder}: is a folder; format bt reads a file"),
        ("hku", [xyz], [], f"{xyz}: is not a folder; format hku reads a folder"),
        ("tum", [xyz], [], f"{xyz}: is not a folder; format tum reads a folder"),
        ("xyz", [xyz], ["--config", str(folder)], f"{folder}: is a folder, not a config file"),
    ]:
        r = run_map(crmap_tool, fmt, inputs, out, *extra)
        assert r.returncode == 1 and message in r.stderr, r.stderr
        assert not out.exists()
    r = run_map(crmap_tool, "xyz", [xyz], folder)
    assert r.returncode != 0 and f"--out: {folder} is a folder" in r.stderr, r.stderr
    assert list(folder.iterdir()) == []
    # An output whose folder does not exist is refused before any work, naming the folder.
    for argv in (["map", "--format", "xyz", "--out", str(tmp_path / "nodir" / "x.vdb"), str(xyz)],
                 ["experiment", "stereo", "--json", str(tmp_path / "nodir" / "x.json")],
                 ["bench", "--keyframes", "1", "--json", str(tmp_path / "nodir" / "x.json")]):
        r = subprocess.run([str(crmap_tool), *argv], capture_output=True, text=True, timeout=60)
        assert r.returncode != 0 and f"the folder {tmp_path / 'nodir'} does not exist" in r.stderr, (argv, r.stderr)
    assert not (tmp_path / "nodir").exists()
    r = subprocess.run([str(crmap_tool), "info", str(folder)], capture_output=True, text=True)
    assert r.returncode == 1 and str(folder) in r.stderr


def write_ply(path, points, fmt="binary_little_endian"):
    """A PLY written by hand from the specification (Turk's format): a vertex element of float x y z and an
    intensity (uchar) the reader must skip, then a face element of one triangle, which it must skip too."""
    header = (f"ply\nformat {fmt} 1.0\ncomment written by test_tool.py\nelement vertex {len(points)}\n"
              "property float x\nproperty float y\nproperty float z\nproperty uchar intensity\n"
              "element face 1\nproperty list uchar int vertex_indices\nend_header\n")
    if fmt == "ascii":
        body = "".join(f"{x!r} {y!r} {z!r} 7\n" for x, y, z in points) + "3 0 1 2\n"
        path.write_bytes(header.encode() + body.encode())
    else:
        body = b"".join(struct.pack("<fffB", x, y, z, 7) for x, y, z in points) + struct.pack("<B3i", 3, 0, 1, 2)
        path.write_bytes(header.encode() + body)
    return path


def test_map_command_reads_ply_as_it_reads_xyz(tmp_path, crmap_tool):
    """`crmap map --format ply`: the same world points as a PLY (binary or ascii, with properties and
    elements besides x y z) and as an .xyz file give the same map bit for bit, the PLY seen from
    ply.origin like the xyz from xyz.origin. Coordinates are multiples of 1/16 m, exact in float32 and
    in the text, so both readers hand the integrator the same floats and no tolerance is needed."""
    points = [(3.0, k / 16.0, 0.5) for k in range(-16, 17)]
    xyz = tmp_path / "w.xyz"
    xyz.write_text("".join(f"{x} {y} {z}\n" for x, y, z in points))
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"voxel_size_m": 0.25, "xyz": {"origin": [0, 0, 0.5]}, "ply": {"origin": [0, 0, 0.5]}}))
    ref = tmp_path / "xyz.vdb"
    r = run_map(crmap_tool, "xyz", [xyz], ref, config=cfg)
    assert r.returncode == 0, r.stderr
    expected = snapshot(crmap.Map.load(ref))
    assert len(expected["mean"]) > 0
    for fmt in ("binary_little_endian", "ascii"):
        ply = write_ply(tmp_path / f"w-{fmt}.ply", points, fmt)
        out = tmp_path / f"{fmt}.vdb"
        r = run_map(crmap_tool, "ply", [ply], out, config=cfg)
        if r.returncode == 1 and "no PCL support" in r.stderr:
            # A build without PCL: the reader's BackendError reaches the user, naming the file.
            assert str(ply) in r.stderr and not out.exists(), r.stderr
            pytest.skip("crmap built without PCL: " + r.stderr.strip())
        assert r.returncode == 0, r.stderr
        m = crmap.Map.load(out)
        assert same(snapshot(m), expected), fmt
        # The wall (x = 3 m) is where the evidence of occupancy lies: its voxel's mean is above the prior's.
        assert m.mean(np.array([[3.0, 0.0, 0.5]]))[0] > m.prior_mean, fmt
    defaults = json.loads(subprocess.run([str(crmap_tool), "map", "--print-config"], check=True, capture_output=True,
                                         text=True).stdout)
    assert defaults["ply"] == {"origin": [0.0, 0.0, 0.0]}


def test_map_command_names_a_bad_ply_and_writes_nothing(tmp_path, crmap_tool):
    out = tmp_path / "out.vdb"
    # A header claiming far more vertices than the bytes after it can hold: refused before PCL allocates.
    liar = tmp_path / "liar.ply"
    liar.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\n"
                     b"property float y\nproperty float z\nend_header\n" + b"\0" * 24)
    no_z = tmp_path / "noz.ply"
    no_z.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n")
    empty = write_ply(tmp_path / "empty.ply", [])
    for inputs, message in [
        ([liar], "liar.ply:3: element vertex claims 1000000000 records of at least 12 bytes; the 24 bytes after the "
                 "header cannot hold them"),
        ([no_z], "noz.ply:6: the vertex element has no 'z' property"),
        ([empty], "empty.ply: no rays to integrate (the file holds no points)"),
        ([tmp_path / "missing.ply"], "missing.ply"),
    ]:
        r = run_map(crmap_tool, "ply", inputs, out)
        if "no PCL support" in r.stderr:
            assert r.returncode == 1 and not out.exists(), r.stderr
            pytest.skip("crmap built without PCL: " + r.stderr.strip())
        assert r.returncode == 1 and message in r.stderr, r.stderr
        assert not out.exists()


def test_output_names_are_read_as_the_user_means_them(tmp_path, crmap_tool):
    """An upper-case .BT is an OctoMap tree; two spellings of one file are one file; a --data folder
    without the data is an error, not a silent switch to the synthetic room."""
    out = tmp_path / "tree.BT"
    r = run_map(crmap_tool, "xyz", [wall_xyz(tmp_path / "w.xyz")], out)
    if octomap_missing() is None:
        assert r.returncode == 0, r.stderr
        assert out.read_bytes().startswith(b"# Octomap OcTree binary file")
    else:  # a build without OctoMap says so: it is a .bt all the same
        assert r.returncode == 1 and "no OctoMap support" in r.stderr and not out.exists()
    vdb = tmp_path / "m.vdb"
    assert run_map(crmap_tool, "xyz", [tmp_path / "w.xyz"], vdb).returncode == 0
    r = subprocess.run([str(crmap_tool), "export", str(vdb), "--ply", str(tmp_path / "same.x"),
                        "--pcd", str(tmp_path / "." / "same.x")], capture_output=True, text=True)
    assert r.returncode == 1 and "name the same file" in r.stderr and not (tmp_path / "same.x").exists()
    r = subprocess.run([str(crmap_tool), "demo", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "d")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "holds no lidar3d_hku1/" in r.stderr and not (tmp_path / "d").exists()
