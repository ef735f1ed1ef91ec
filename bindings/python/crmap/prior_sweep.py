"""How the map's prior behaves across voxel sizes on the real data (docs/prior.md).

For each data set at the voxel sizes that fit it, and for each prior: the mean free path λ
(prior_mean = 0, prior_free_path_m = λ: an unknown voxel of edge s blocks a ray with chance 1 − e^(−s/λ)),
the uniform prior (prior_mean 0.5) and the demo's prior_mean 0.1, every other option left at its default.
It measures

- whether the map learns: the largest |mean − prior mean| over the stored voxels, the share of them whose
  mean moved by more than 0.05, and the share the planner calls FREE / OCCUPIED;
- held-out ray consistency (crm.md §6): the share of held-out rays whose voxels before the return are all
  FREE and whose return voxel is OCCUPIED;
- TUM: Pearson correlation of the std of hit voxels with their range from the camera;
- Middlebury: MAE, Pearson r(|e|, σ) and Ic(γ=1) per voxel against the ground-truth surface, with the
  protocol of `crmap experiment stereo` (SGBM, σ_d and ε from the matching errors, every 2nd pixel in
  both directions), next to a one-scan OctoMap log-odds map of the same rays.

    PYTHONPATH=build/python /usr/bin/python3 -m crmap.prior_sweep --data ../shared/data \\
        --json prior.json --markdown prior.md [--quick] [--sets tum,hku] [--lambdas 0.5,1,2]

Uses only the public Python API of the module, and _cpp_defaults() for the default prior strength it names.
"""
import argparse
import json
import math
import os
import shlex
import sys
import time

import numpy as np

import crmap
from crmap import evaluation as ev

LAMBDAS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
SETS = ("middlebury", "tum", "hku", "carmen")


def priors(lambdas):
    """(label, Map keyword arguments) of every prior swept."""
    out = [(f"λ={lam:g}", dict(prior_mean=0.0, prior_free_path_m=lam)) for lam in lambdas]
    out.append(("uniform 0.5", dict(prior_mean=0.5)))
    out.append(("mean 0.1", dict(prior_mean=0.1)))
    return out


def voxel_centres(index, s):
    """Centres of voxels given by crmap's indices (index_of is floor(p / s + 1/2))."""
    return index.astype(np.float64) * s


def learning(m):
    """Whether the map moved away from its prior, over its stored voxels."""
    v = m.voxels()
    pm = float(m.prior_mean)
    moved = np.abs(v["mean"].astype(np.float64) - pm)
    st = m.state(voxel_centres(v["index"], m.voxel_size_m)) if len(moved) else np.zeros(0, np.uint8)
    n = max(1, len(moved))
    return {
        "voxels": int(len(moved)),
        "prior_mean": pm,
        "prior_std": float(m.prior_std),
        "max_abs_moved": float(moved.max()) if len(moved) else 0.0,
        "share_moved_0_05": float((moved > 0.05).sum() / n),
        "share_free": float((st == crmap.FREE).sum() / n),
        "share_occupied": float((st == crmap.OCCUPIED).sum() / n),
    }


def hit_share_occupied(m, pts):
    """The share of return points whose voxel the map calls OCCUPIED."""
    if len(pts) == 0:
        return 0.0
    return float((m.state(pts) == crmap.OCCUPIED).mean())


def back_project(depth, K, T, keep, max_range_m):
    """World points of the pixels where keep(u, v) holds, with depth in (0, max_range_m)."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth.astype(np.float64)
    ok = keep(u, v) & np.isfinite(z) & (z > 0) & (z < max_range_m)
    x = (u[ok] - K[0, 2]) / K[0, 0] * z[ok]
    y = (v[ok] - K[1, 2]) / K[1, 1] * z[ok]
    p = np.stack([x, y, z[ok]], axis=1)
    return p @ T[:3, :3].T + T[:3, 3]


def pearson(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 3 or a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


class Sweep:
    def __init__(self, data, lambdas, quick, backend):
        self.data, self.lambdas, self.quick, self.backend = data, lambdas, quick, backend

    def command(self, name):
        """The command that reproduces one data set's table."""
        parts = ["PYTHONPATH=build/python", "/usr/bin/python3", "-m", "crmap.prior_sweep", "--data",
                 shlex.quote(self.data), "--sets", name]
        if tuple(self.lambdas) != LAMBDAS:
            parts += ["--lambdas", ",".join(f"{x:g}" for x in self.lambdas)]
        if self.quick:
            parts.append("--quick")
        if self.backend != "cpu":
            parts += ["--backend", self.backend]
        return " ".join(parts)

    def new_map(self, s, kw):
        return crmap.Map(voxel_size_m=s, **kw)

    def build(self, s, kw, feed):
        """A map of voxel size s and prior kw fed by feed(integrator); returns it and the seconds feeding took."""
        m = self.new_map(s, kw)
        integ = crmap.Integrator(m, backend=self.backend)
        t0 = time.perf_counter()
        feed(integ)
        return m, time.perf_counter() - t0

    # ---------------------------------------------------------------------------------------------
    # Middlebury: one SGBM frame per scene, as `crmap experiment stereo`.

    def middlebury(self, prior_list=None):
        prior_list = prior_list or priors(self.lambdas)
        scenes = ("Adirondack",) if self.quick else ("Adirondack", "Motorcycle", "Piano")
        stride = 2
        rows = []
        for name in scenes:
            sc = crmap.MiddleburyScene(os.path.join(self.data, "stereo_middlebury", name))
            c = sc.calib
            matched = crmap.match_stereo_sgbm(sc.left_path, sc.right_path, c.ndisp)
            gt = sc.disparity_gt
            ok = np.isfinite(matched) & np.isfinite(gt) & (sc.mask_nonoccluded == 255)
            err = (matched - gt)[ok].astype(np.float64)
            med = np.median(err)
            sigma_d = max(0.05, 1.4826 * float(np.median(np.abs(err - med))))
            eps = float(np.clip((np.abs(err - med) > 4.0 * sigma_d).sum() / max(1, len(err)), 0.005, 0.5))
            fb = c.focal_px * c.baseline_m
            K = c.K
            gd = gt.astype(np.float64) + c.doffs_px
            gz = np.where(np.isfinite(gd) & (gd > 0), fb / np.where(gd > 0, gd, 1.0), np.nan)
            max_depth = float(np.nanmax(gz))
            model = crmap.StereoModel(focal_px=c.focal_px, baseline_m=c.baseline_m, sigma_disparity_px=sigma_d,
                                      spurious_rate=eps, max_range_m=1.2 * max_depth, min_range_m=0.5)
            md = matched.astype(np.float64) + c.doffs_px
            depth = np.where(np.isfinite(md) & (md > 0), fb / np.where(md > 0, md, 1.0), np.nan)
            on_grid = lambda u, v: (u % stride == 0) & (v % stride == 0)  # noqa: E731
            held_px = lambda u, v: (u % 4 == 1) & (v % 4 == 1)  # noqa: E731  (never on the mapped grid)
            eye = np.eye(4)
            mapped_pts = back_project(depth, K, eye, on_grid, model.max_range_m)
            held_pts = back_project(depth, K, eye, held_px, model.max_range_m)
            truth_pts = back_project(gz, K, eye, lambda u, v: np.ones_like(u, bool), np.inf)
            strided = matched.copy()
            h, w = strided.shape
            vv, uu = np.mgrid[0:h, 0:w]
            strided[~on_grid(uu, vv)] = np.nan
            for s in (0.02, 0.05):
                truth = _keys(_index(truth_pts, s))
                lo_known, lo_occ = _logodds_one_scan(mapped_pts, np.zeros(3), s)
                for label, kw in prior_list:
                    m = self.new_map(s, kw)
                    t0 = time.perf_counter()
                    m.integrate_disparity_image(strided, c, eye, model, backend=self.backend)
                    secs = time.perf_counter() - t0
                    v = m.voxels()
                    keys = _keys(v["index"])
                    common = np.isin(keys, lo_known)
                    k = keys[common]
                    tr = np.isin(k, truth).astype(float)
                    crm = ev.error_stats(tr, v["mean"][common], v["std"][common])
                    lo_mean = np.where(np.isin(k, lo_occ), 0.7, 0.4)
                    lo = ev.error_stats(tr, lo_mean, np.sqrt(lo_mean * (1 - lo_mean)))
                    row = {"scene": name, "voxel_size_m": s, "prior": label, "sigma_disparity_px": sigma_d,
                           "outlier_rate": eps, "rays": int(len(mapped_pts)), "seconds": secs,
                           "ray_consistency": ev.ray_consistency(m, held_pts, np.zeros(3), model.max_range_m),
                           "hit_share_occupied": hit_share_occupied(m, held_pts),
                           "crm": crm, "logodds": lo}
                    row.update(learning(m))
                    rows.append(row)
                    _progress("middlebury", row)
        return rows

    # ---------------------------------------------------------------------------------------------
    # TUM RGB-D: frames 0..n-2 mapped (every 2nd pixel), the last held out (every 4th pixel).

    def tum(self):
        seq = crmap.TumSequence(os.path.join(self.data, "rgbd_tum_fr2_pioneer"))
        n = len(seq)
        kinect = crmap.StereoModel(focal_px=525.0, baseline_m=0.075, sigma_disparity_px=0.2, max_range_m=6.0,
                                   min_range_m=0.5)
        K = seq.K
        mapped = list(range(n - 1))
        if self.quick:
            mapped = mapped[-3:]
        every4 = lambda u, v: (u % 4 == 0) & (v % 4 == 0)  # noqa: E731
        held = seq.depth_m(n - 1)
        T_held = seq.T_world_camera(n - 1)
        held_pts = back_project(held, K, T_held, every4, kinect.max_range_m)
        last = mapped[-1]
        T_last = seq.T_world_camera(last)
        last_pts = back_project(seq.depth_m(last), K, T_last, every4, kinect.max_range_m)
        frames = [(seq.depth_m(i), seq.T_world_camera(i)) for i in mapped]
        rows = []
        for s in (0.02, 0.05, 0.1):
            # Hit voxels of the last mapped frame, once each, with their range from that camera.
            idx, first = np.unique(_index(last_pts, s), axis=0, return_index=True)
            centres = voxel_centres(idx, s)
            rng = np.linalg.norm(last_pts[first] - T_last[:3, 3], axis=1)
            for label, kw in priors(self.lambdas):
                m, secs = self.build(s, kw, lambda integ: [integ.integrate_depth_image(depth, K, T, kinect, stride=2)
                                                           for depth, T in frames])
                row = {"voxel_size_m": s, "prior": label, "frames_mapped": len(frames), "seconds": secs,
                       "held_out_rays": int(len(held_pts)),
                       "ray_consistency": ev.ray_consistency(m, held_pts, T_held[:3, 3], kinect.max_range_m),
                       "hit_share_occupied": hit_share_occupied(m, held_pts),
                       "corr_hit_std_range": pearson(m.std(centres), rng)}
                row.update(learning(m))
                rows.append(row)
                _progress("tum", row)
        return rows

    # ---------------------------------------------------------------------------------------------
    # HKU Livox keyframes: 60 mapped, the next 10 held out.

    def hku(self):
        d = os.path.join(self.data, "lidar3d_hku1")
        poses = crmap.read_kitti_poses(os.path.join(d, "optimized_poses.txt"))
        ext = np.array(crmap.HKU_LIDAR_IN_BODY)  # the LiDAR origin in the body frame, as the C++ reader has it
        n_map, n_held = (20, 5) if self.quick else (60, 10)

        def frame(i):
            T = poses[i]
            p = crmap.read_pcd(os.path.join(d, "Scans", f"{i:06d}.pcd")).astype(np.float64)
            return p @ T[:3, :3].T + T[:3, 3], T[:3, :3] @ ext + T[:3, 3]

        mapped = [frame(i) for i in range(n_map)]
        held = [frame(i) for i in range(n_map, n_map + n_held)]
        lidar = crmap.LidarModel()
        rows = []
        for s in (0.1, 0.2, 0.4):
            for label, kw in priors(self.lambdas):
                m, secs = self.build(s, kw, lambda integ: [integ.integrate_points(pts, o, lidar) for pts, o in mapped])
                rc = [ev.ray_consistency(m, p, o, lidar.max_range_m) for p, o in held]
                w = [len(p) for p, _ in held]
                row = {"voxel_size_m": s, "prior": label, "keyframes_mapped": n_map, "keyframes_held_out": n_held,
                       "seconds": secs, "ray_consistency": float(np.average(rc, weights=w)),
                       "hit_share_occupied": float(np.mean([hit_share_occupied(m, p) for p, _ in held]))}
                row.update(learning(m))
                rows.append(row)
                _progress("hku", row)
        return rows

    # ---------------------------------------------------------------------------------------------
    # CARMEN Intel log: every 4th scan mapped, every 20th (offset 2) held out.

    def carmen(self):
        max_range = 20.0
        scans = crmap.read_carmen(os.path.join(self.data, "laser2d_carmen", "intel-corrected.log.gz"),
                                  no_return_at_m=81.0, max_range_m=max_range)
        if self.quick:
            scans = scans[:300]
        mapped = [(sc["points_world"], np.array(sc["origin_world"])) for k, sc in enumerate(scans) if k % 4 == 0]
        held = [(sc["points_world"], np.array(sc["origin_world"])) for k, sc in enumerate(scans) if k % 20 == 2]
        lidar = crmap.LidarModel(sigma_m=0.03, max_range_m=max_range)
        rows = []
        for s in (0.05, 0.1, 0.2):
            for label, kw in priors(self.lambdas):
                m, secs = self.build(s, kw, lambda integ: [integ.integrate_points(pts, o, lidar) for pts, o in mapped])
                ret = [(p[np.linalg.norm(p - o, axis=1) < max_range * (1 - 1e-6)], o) for p, o in held]
                rc = [ev.ray_consistency(m, p, o, max_range) for p, o in ret]
                w = [max(1, len(p)) for p, _ in ret]
                row = {"voxel_size_m": s, "prior": label, "scans_mapped": len(mapped), "scans_held_out": len(held),
                       "seconds": secs, "ray_consistency": float(np.average(rc, weights=w)),
                       "hit_share_occupied": float(np.average([hit_share_occupied(m, p) for p, _ in ret], weights=w))}
                row.update(learning(m))
                rows.append(row)
                _progress("carmen", row)
        return rows


def _index(pts, s):
    """crmap's voxel index of each point, floor(p / s + 1/2) (Map.index_of)."""
    return np.floor(np.asarray(pts, np.float64) / s + 0.5).astype(np.int64)


def _keys(index):
    """One int64 per voxel index (each component within ±2^20)."""
    i = np.asarray(index, np.int64) + (1 << 20)
    return (i[:, 0] << 42) | (i[:, 1] << 21) | i[:, 2]


def _logodds_one_scan(pts, origin, s, step=0.25):
    """The voxels one OctoMap insertPointCloud of these returns knows, and those it calls occupied. One
    scan updates every voxel once: a return's voxel by the hit (P = 0.7), every other voxel a ray
    crosses by the miss (P = 0.4). Crossed voxels found by sampling each ray every `step` voxels."""
    occ = np.unique(_keys(_index(pts, s)))
    known = [occ]
    d = pts - origin
    length = np.linalg.norm(d, axis=1)
    for lo in range(0, len(pts), 2000):
        dd, ll = d[lo:lo + 2000], length[lo:lo + 2000]
        n = int(math.ceil(ll.max() / (step * s))) + 1
        t = np.linspace(0.0, 1.0, n)
        samples = origin + dd[:, None, :] * t[None, :, None]
        keys = _keys(_index(samples.reshape(-1, 3), s))
        known.append(np.unique(keys))
    return np.unique(np.concatenate(known)), occ


def _progress(name, row):
    print(f"  [{name}] s={row['voxel_size_m']:g} {row['prior']:>11}: rc={row.get('ray_consistency', float('nan')):.3f} "
          f"moved>0.05={row['share_moved_0_05']:.3f} max={row['max_abs_moved']:.3f} ({row['seconds']:.1f} s)",
          file=sys.stderr, flush=True)


# -------------------------------------------------------------------------------------------------
# Markdown

def _f(x, n=3):
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{n}f}"


def markdown(results, commands):
    out = []
    if "prior_std" in results:
        out.append("## Prior at each voxel size\n\nProduced by: `" + commands["prior_std"] + "`\n")
        kappa = crmap._crmap._cpp_defaults()["MapOptions"]["prior_strength"]
        out.append(f"Realised prior mean / prior std of the discretised Beta(μκ, (1 − μ)κ), κ = {kappa:g} (the default strength).\n")
        sizes = sorted({r["voxel_size_m"] for r in results["prior_std"]})
        out.append("| prior | " + " | ".join(f"s = {s:g} m" for s in sizes) + " |")
        out.append("|---|" + "---|" * len(sizes))
        for label in dict.fromkeys(r["prior"] for r in results["prior_std"]):
            cells = {r["voxel_size_m"]: r for r in results["prior_std"] if r["prior"] == label}
            out.append(f"| {label} | " + " | ".join(f"{_f(cells[s]['prior_mean'], 4)} / {_f(cells[s]['prior_std'], 3)}"
                                                     for s in sizes) + " |")
        out.append("")
    common = [("voxels", "voxels", 0), ("prior mean", "prior_mean", 4), ("prior std", "prior_std", 3), ("max abs moved", "max_abs_moved", 3),
              ("moved > 0.05", "share_moved_0_05", 3), ("FREE", "share_free", 3), ("OCCUPIED", "share_occupied", 3),
              ("held-out returns OCCUPIED", "hit_share_occupied", 3), ("ray consistency", "ray_consistency", 3)]
    for name in SETS + ("middlebury_strength",):
        if name not in results:
            continue
        rows = results[name]
        out.append(f"## {name}\n\nProduced by: `{commands[name]}`\n")
        cols = list(common)
        if name == "tum":
            cols.append(("corr(std, range) of hit voxels", "corr_hit_std_range", 3))
        if name.startswith("middlebury"):
            head = ["scene", "s (m)", "prior"] + [c[0] for c in cols] + [
                "MAE CRM", "MAE log-odds", "Pearson CRM", "Ic1/voxel CRM", "Ic1/voxel log-odds", "Ic1 ratio"]
        else:
            head = ["s (m)", "prior"] + [c[0] for c in cols]
        out.append("| " + " | ".join(head) + " |")
        out.append("|" + "---|" * len(head))
        for r in rows:
            cells = ([r["scene"]] if name.startswith("middlebury") else []) + [f"{r['voxel_size_m']:g}", r["prior"]]
            for _, key, n in cols:
                cells.append(str(r[key]) if n == 0 else _f(r[key], n))
            if name.startswith("middlebury"):
                a, b = r["crm"], r["logodds"]
                ratio = a["ic1_per_voxel"] / b["ic1_per_voxel"] if b["ic1_per_voxel"] > 0 else float("nan")
                cells += [_f(a["mae"], 4), _f(b["mae"], 4), _f(a["pearson"], 3), _f(a["ic1_per_voxel"], 4),
                          _f(b["ic1_per_voxel"], 4), _f(ratio, 2)]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def prior_table(lambdas, sizes=(0.02, 0.05, 0.1, 0.2, 0.4)):
    rows = []
    for s in sizes:
        for label, kw in priors(lambdas):
            m = crmap.Map(voxel_size_m=s, **kw)
            rows.append({"voxel_size_m": s, "prior": label, "prior_mean": float(m.prior_mean),
                         "prior_std": float(m.prior_std),
                         "target_mean": kw["prior_mean"] or -math.expm1(-s / kw["prior_free_path_m"])})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m crmap.prior_sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="the real data folder (../shared/data)")
    ap.add_argument("--json", help="write every figure here")
    ap.add_argument("--markdown", help="write the tables here")
    ap.add_argument("--sets", default=",".join(SETS), help=f"comma-separated subset of {','.join(SETS)}")
    ap.add_argument("--lambdas", default=",".join(f"{x:g}" for x in LAMBDAS), help="mean free paths λ (m)")
    ap.add_argument("--quick", action="store_true", help="a small subset of every data set (a smoke run)")
    ap.add_argument("--strengths", default="",
                    help="also Middlebury at these prior strengths κ (e.g. 0.5,1,2,4) with λ = --strength-lambda")
    ap.add_argument("--strength-lambda", type=float, default=1.0, help="λ (m) of the --strengths table")
    ap.add_argument("--backend", default="cpu", help="integration backend (batched backends differ from sequential CRM by batching, docs/performance.md)")
    a = ap.parse_args(argv)
    sets = [x for x in a.sets.split(",") if x]
    for x in sets:
        if x not in SETS:
            ap.error(f"--sets: unknown data set '{x}' (known: {', '.join(SETS)})")
    try:
        lambdas = [float(x) for x in a.lambdas.split(",") if x]
    except ValueError:
        ap.error(f"--lambdas: not a list of numbers: '{a.lambdas}'")
    if not lambdas or not all(x > 0 and math.isfinite(x) for x in lambdas):
        ap.error("--lambdas: needs positive, finite mean free paths")
    sw = Sweep(a.data, lambdas, a.quick, a.backend)
    results, commands = {}, {}
    base = sw.command("''")  # no data set: the prior table alone
    results["prior_std"] = prior_table(lambdas)
    commands["prior_std"] = base
    for name in sets:
        t0 = time.perf_counter()
        results[name] = getattr(sw, name)()
        commands[name] = sw.command(name)
        print(f"{name}: {time.perf_counter() - t0:.0f} s; reproduce with: {commands[name]}", file=sys.stderr)
    if a.strengths:
        kappas = [float(x) for x in a.strengths.split(",") if x]
        lam = a.strength_lambda
        plist = [(f"λ={lam:g} κ={k:g}", dict(prior_mean=0.0, prior_free_path_m=lam, prior_strength=k)) for k in kappas]
        results["middlebury_strength"] = sw.middlebury(plist)
        commands["middlebury_strength"] = (sw.command("''") + f" --strengths {a.strengths} --strength-lambda {lam:g}")
    results["commands"] = commands
    text = markdown(results, commands)
    print(text)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=1)
    if a.markdown:
        with open(a.markdown, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
