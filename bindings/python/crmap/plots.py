"""Plots of a `crmap eval` result (the JSON of crmap.evaluation.run or `crmap eval`), with matplotlib.

`crmap eval --out DIR` writes DIR/result.json (DIR/sweep.json) and prints the command that draws them:

    python3 -m crmap.plots DIR/result.json DIR     # prints the PNG files it wrote

The plotting itself needs only the standard library, NumPy and matplotlib (Debian python3-matplotlib),
not the compiled module: run as a plain script (python3 plots.py RESULT.json OUT_DIR) it works without
the rest of the package.
"""
import json
import os
import sys

MAPS = (("crm", "CRM"), ("logodds", "OctoMap (default model)"), ("logodds_ramp", "log-odds ramp"))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)  # atomic: a reader never sees half a PNG


def plot_series(result, path):
    """MAE and Pearson r(|e|, σ) against the number of scans, for CRM and both log-odds maps."""
    plt = _pyplot()
    s = result["series"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for key, label in MAPS:
        a.plot(s["scans"], s[key]["mae"], marker="o", ms=3, label=label)
        b.plot(s["scans"], s[key]["pearson"], marker="o", ms=3, label=label)
    a.set_xlabel("scans integrated")
    a.set_ylabel("MAE of occupancy (truth − mean)")
    b.set_xlabel("scans integrated")
    b.set_ylabel("Pearson r(|e|, σ)")
    a.set_title("error")
    b.set_title("does σ mark the error?")
    a.legend()
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.suptitle(f"{result['scenario']}: σ = {result['sigma_voxels']} voxels ({result['sigma_m']:.3f} m)")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_histogram(result, path):
    """Histogram of |e| − 2σ per map: mass right of 0 is error the map did not own up to."""
    plt = _pyplot()
    h = result["histogram"]
    edges = h["edges"]
    fig, ax = plt.subplots(figsize=(7, 4))
    total = max(1, sum(h["crm"]))
    for key, label in MAPS:
        ax.stairs([c / total for c in h[key]], edges, label=label)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("|e| − 2σ (occupancy)")
    ax.set_ylabel("share of compared voxels")
    ax.set_title(f"{result['voxels_compared']} voxels; right of 0: error beyond 2σ")
    ax.legend()
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_slice(result, path):
    """Top-down |e| beside σ in one voxel layer, for CRM and OctoMap (white: never updated)."""
    import numpy as np

    plt = _pyplot()
    sl = result["slice"]
    w, h, s = sl["width"], sl["height"], sl["voxel_size_m"]
    extent = (sl["x0_m"] - s / 2, sl["x0_m"] + (w - 0.5) * s, sl["y0_m"] - s / 2, sl["y0_m"] + (h - 0.5) * s)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for row, (key, label) in enumerate(MAPS[:2]):
        for col, (q, name) in enumerate((("abs_error", "|e|"), ("std", "σ"))):
            grid = np.array([np.nan if v is None else v for v in sl[key][q]], dtype=float).reshape(h, w)
            ax = axes[row][col]
            im = ax.imshow(grid, origin="lower", extent=extent, vmin=0.0, vmax=1.0 if q == "abs_error" else 0.5,
                           cmap="magma" if q == "abs_error" else "viridis")
            ax.set_title(f"{label}: {name}")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            fig.colorbar(im, ax=ax, label=f"{name} (occupancy)")
    fig.suptitle(f"voxel layer at z = {sl['z_m']:.2f} m")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_sweep(result, path):
    """MAE and Ic(γ = 1) against the noise level, for each map."""
    plt = _pyplot()
    rows = result["rows"]
    sig = [r["sigma_voxels"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for key, label in MAPS:
        a.plot(sig, [r["mae_" + key] for r in rows], marker="o", label=label)
        b.plot(sig, [r["ic1_" + key] for r in rows], marker="o", label=label)
    b.plot(sig, [r["ic1_crm_scaled_std"] for r in rows], marker="o", ls="--", color="C0", label="CRM, σ·0.5/σ_prior")
    b.legend()
    a.set_xlabel("sensor noise σ (voxel sizes)")
    a.set_ylabel("MAE of occupancy")
    b.set_xlabel("sensor noise σ (voxel sizes)")
    b.set_ylabel("Ic(γ = 1), summed over voxels")
    a.legend()
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot(result, out_dir):
    """Writes the plots of a scenario result (or of a sweep) into out_dir; returns their paths. Raises
    ValueError for a result that is neither (such as `crmap eval real`'s, which has no series to plot)."""
    if not isinstance(result, dict) or not ("rows" in result or "series" in result):
        raise ValueError("not a scenario's or a sweep's result (crmap eval NAME --out DIR writes one as result.json; "
                         "eval real's figures are its tables)")
    os.makedirs(out_dir, exist_ok=True)
    if "rows" in result:
        paths = [os.path.join(out_dir, "sweep.png")]
        plot_sweep(result, paths[0])
        return paths
    paths = [os.path.join(out_dir, n) for n in ("mae_pearson.png", "error_minus_2std.png", "error_and_std_slice.png")]
    plot_series(result, paths[0])
    plot_histogram(result, paths[1])
    plot_slice(result, paths[2])
    return paths


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python3 -m crmap.plots RESULT.json OUT_DIR")
    try:
        with open(sys.argv[1]) as f:
            res = json.load(f)
        for p in plot(res, sys.argv[2]):
            print(p)
    except ImportError as e:
        sys.exit(f"crmap.plots: {e} (install python3-matplotlib)")
    except (OSError, ValueError) as e:
        sys.exit(f"crmap.plots: {sys.argv[1]}: {e}")
