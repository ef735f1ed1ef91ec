"""The evaluation suite from Python and from `crmap eval`: metrics against hand-computed values, a
scenario's result, the plots (existence and sane content, not pixels), the CLI's JSON and the plotting
command it prints."""
import json
import os
import pathlib
import shlex
import subprocess
import sys

import numpy as np
import pytest

import crmap
import crmap.evaluation as ev
from conftest import octomap_missing
from test_tool import png_size

REQUIRED = ("mae_crm", "mae_logodds", "pearson_crm", "pearson_logodds", "ic1_crm", "ic1_logodds")


def test_metrics_match_hand_computed_values():
    e = ev.error_stats([1, 0, 0], [0.5, 0.1, 0.2], [0.2, 0.1, 0.3])
    assert e["voxels"] == 3
    assert e["mae"] == pytest.approx(0.8 / 3)
    assert e["ic1"] == pytest.approx(0.3) and e["ic2"] == pytest.approx(0.1)
    c = ev.confusion([1, 0], [crmap.OCCUPIED, crmap.UNKNOWN], [0.9, 0.5], [0.05, 0.2])
    assert c["counts"] == ((1, 0, 0), (0, 0, 1))
    assert c["unknown_rate"] == 0.5
    with pytest.raises(crmap.ConfigError):
        ev.error_stats([1, 0], [0.5], [0.1])
    with pytest.raises(ValueError):
        ev.error_stats(np.zeros((2, 2)), [0.5], [0.1])


def test_ray_consistency_of_a_carved_wall():
    # A wall at x = 2 m seen head-on many times: held-out rays to it are consistent.
    m = crmap.Map(voxel_size_m=0.1, prior_mean=0.1)
    ys = np.linspace(-0.5, 0.5, 21)
    pts = np.array([[2.0, y, 0.0] for y in ys])
    for _ in range(20):
        m.integrate_points(pts, np.zeros(3), crmap.LidarModel(sigma_m=0.02))
    assert ev.ray_consistency(m, pts[5:15], np.zeros(3), 30.0) > 0.9
    assert ev.ray_consistency(crmap.Map(), pts, np.zeros(3), 30.0) == 0.0  # an empty map explains nothing


def scenario_or_skip(call, *args, **options):
    """A scenario run, which feeds an OctoMap log-odds map beside the CRM map: skipped, with the library's
    reason, in a build without OctoMap; any other error is the test's."""
    try:
        return call(*args, **options)
    except crmap.BackendError as e:
        if octomap_missing() is None:
            raise
        pytest.skip(f"the scenarios compare with OctoMap: {e}")


@pytest.fixture(scope="module")
def lidar_result():
    return scenario_or_skip(ev.run, "lidar", rounds=1, voxel_size_m=0.2)


def test_scenario_result_and_plots(lidar_result, tmp_path):
    r = lidar_result
    for k in REQUIRED:
        assert np.isfinite(r[k]), k
    assert len(r["series"]["scans"]) == r["scans"] == 8
    assert 0 <= r["mae_crm"] <= 1 and -1 <= r["pearson_crm"] <= 1
    paths = ev.plot(r, str(tmp_path))
    assert [p.split("/")[-1] for p in paths] == ["mae_pearson.png", "error_minus_2std.png", "error_and_std_slice.png"]
    import matplotlib.image as mpimg

    for p in paths:
        w, h = png_size(tmp_path / p.split("/")[-1])
        assert w >= 600 and h >= 400
        img = mpimg.imread(p)
        # Sane content: not blank, several colours (lines, colour maps, labels).
        assert img[..., :3].std() > 0.05
        assert len(np.unique((img[..., :3] * 31).astype(int).reshape(-1, 3), axis=0)) > 20


def test_scenario_names_and_an_unknown_one():
    assert set(ev.scenarios()) == {"default", "lidar", "stereo"}
    with pytest.raises(crmap.ConfigError):
        ev.run("nonsense")


def test_sweep_rows_and_plot(tmp_path):
    s = scenario_or_skip(ev.sweep, [0.5, 2.0], scenario="lidar", rounds=1, voxel_size_m=0.2)
    assert [r["sigma_voxels"] for r in s["rows"]] == [0.5, 2.0]
    assert s["markdown"].count("\n") == 4
    (path,) = ev.plot(s, str(tmp_path))
    assert png_size(tmp_path / "sweep.png")[0] > 600


def test_cli_default_json_and_the_plot_command(crmap_tool, tmp_path):
    bad = subprocess.run([str(crmap_tool), "eval", "nonsense"], capture_output=True, text=True)
    assert bad.returncode == 1 and "unknown scenario 'nonsense' (known: default, lidar, stereo, sweep, real)" in bad.stderr
    # `crmap eval --scenario default --json` prints one JSON object (one round here, to keep it short).
    run = subprocess.run([str(crmap_tool), "eval", "--scenario", "default", "--json", "--rounds", "1"],
                         capture_output=True, text=True)
    why = octomap_missing()
    if run.returncode == 1 and why is not None:
        assert "no OctoMap support" in run.stderr, run.stderr  # the reason reaches the user
        pytest.skip(f"the scenarios compare with OctoMap: {run.stderr.strip()}")
    assert run.returncode == 0, run.stderr
    r = json.loads(run.stdout)
    for k in REQUIRED:
        assert isinstance(r[k], float), k
    assert r["scenario"] == "default" and r["scans"] == 8
    # With --out the tool writes result.json and prints, last, the command that draws the plots; the
    # tool itself draws none.
    out = tmp_path / "stereo"
    run = subprocess.run([str(crmap_tool), "eval", "stereo", "--rounds", "1", "--voxel-size", "0.2", "--out", str(out)],
                         capture_output=True, text=True, check=True)
    assert sorted(p.name for p in out.iterdir()) == ["result.json"]
    assert json.loads((out / "result.json").read_text())["scenario"] == "stereo"
    command = shlex.split(run.stdout.strip().splitlines()[-1].split(": ", 1)[1])
    assert command == ["python3", "-m", "crmap.plots", str(out / "result.json"), str(out)]
    # That command, with this interpreter and the crmap package under test, draws the three plots.
    package_root = str(pathlib.Path(crmap.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": package_root}
    drawn = subprocess.run([sys.executable, *command[1:]], capture_output=True, text=True, env=env, check=True)
    pngs = ["error_and_std_slice.png", "error_minus_2std.png", "mae_pearson.png"]
    assert sorted(pathlib.Path(p).name for p in drawn.stdout.split()) == pngs
    assert sorted(p.name for p in out.iterdir()) == pngs + ["result.json"]
    for name in pngs:
        assert png_size(out / name)[0] >= 600
    # --json keeps stdout one JSON object (the hint goes to stderr); --no-plots drops the hint.
    run = subprocess.run([str(crmap_tool), "eval", "stereo", "--rounds", "1", "--voxel-size", "0.2", "--json", "--out",
                          str(tmp_path / "quiet"), "--no-plots"], capture_output=True, text=True, check=True)
    assert json.loads(run.stdout)["scenario"] == "stereo"
    assert "crmap.plots" not in run.stderr and (tmp_path / "quiet" / "result.json").is_file()


def test_plots_of_a_result_without_series_say_so(tmp_path):
    """`crmap eval real` writes tables, not a scenario's series: plotting its JSON is a clear error."""
    from crmap import plots
    with pytest.raises(ValueError, match="not a scenario's or a sweep's result"):
        plots.plot({"sets": []}, str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()
