"""crmap exchange-sim: its JSON report, on a slice of the Intel log."""
import json
import subprocess

import pytest

from conftest import data_dir


@pytest.fixture
def carmen_dir():
    d = data_dir() / "laser2d_carmen"
    if not (d / "intel-corrected.log.gz").is_file():
        pytest.skip(f"CARMEN logs not found at {d} (set CRMAP_DATA)")
    return d


def test_exchange_sim_json_on_the_intel_log(crmap_tool, carmen_dir):
    out = subprocess.run([str(crmap_tool), "exchange-sim", "--data", "intel", "--data-dir", str(carmen_dir.parent),
                          "--robots", "3", "--payload-bytes", "250", "--rate-hz", "15", "--loss", "0.3", "--repeats", "4",
                          "--every", "8", "--json"], check=True, capture_output=True, text=True).stdout
    j = json.loads(out)
    for key in ("bytes_per_voxel_update", "packets_sent", "packets_applied", "packets_rejected",
                "duplicate_applications", "mae_vs_joint"):
        assert key in j
    assert j["duplicate_applications"] == 0 and j["forged_applied"] == 0
    assert j["packets_rejected"] > 0  # the injected forgeries and corruptions
    # 30 % loss per copy, 4 copies: a packet misses a teammate with probability 0.3^4 = 0.8 %.
    assert j["packets_applied_fraction"] >= 0.98
    assert j["factors_unsent"] == 0 and j["mae_vs_joint"] < 0.02
    assert 0 < j["bytes_per_voxel_update"] < 2.0
    assert len(j["per_robot"]) == 3
    assert j["mode"] == "auto" and j["scans_sent_as_scans"] > 0  # a 181-beam scan packet fits 250 bytes
    assert sum(r["scans_applied"] for r in j["per_robot"]) > 0
    for r in j["per_robot"]:  # the choice per scan, one letter each
        assert len(r["scan_modes"]) == r["scans"] and set(r["scan_modes"]) <= {"s", "v"}
        assert r["scan_modes"].count("s") == r["scans_sent_as_scans"]


def test_one_robot_is_its_own_joint_map(crmap_tool, carmen_dir):
    # A team of one: its receiver lists only its own origin (dropped), so nothing is applied and its map
    # is the joint map.
    out = subprocess.run([str(crmap_tool), "exchange-sim", "--data", "intel", "--data-dir", str(carmen_dir.parent),
                          "--robots", "1", "--every", "16", "--json"], check=True, capture_output=True, text=True).stdout
    j = json.loads(out)
    assert len(j["per_robot"]) == 1 and j["packets_sent"] > 0
    assert j["packets_applied"] == 0 and j["mae_vs_joint"] == 0.0


def test_exchange_sim_table_and_bad_options(crmap_tool, carmen_dir):
    out = subprocess.run([str(crmap_tool), "exchange-sim", "--data", "fr079", "--data-dir", str(carmen_dir.parent),
                          "--table", "--every", "50", "--json"], check=True, capture_output=True, text=True).stdout
    t = json.loads(out)["bytes_total"]
    assert t["best_grid"] <= min(t["cell_list"], t["bounding_box"])
    assert 0 < t["scan_mode"] < t["voxel_mode_56"] < t["cell_list"]
    for flag, value in (("--robots", "0"), ("--every", "0"), ("--drain", "-5"), ("--drain", "nan")):
        bad = subprocess.run([str(crmap_tool), "exchange-sim", flag, value], capture_output=True, text=True)
        assert bad.returncode == 1 and flag in bad.stderr, (flag, value, bad.stderr)
    # The table compares formats of planar scans: the 3-D keyframes are named as the wrong input.
    bad = subprocess.run([str(crmap_tool), "exchange-sim", "--data", "hku", "--table"], capture_output=True, text=True)
    assert bad.returncode == 1 and "made from a CARMEN log" in bad.stderr, bad.stderr


def test_exchange_sim_on_hku_keyframes(crmap_tool):
    d = data_dir() / "lidar3d_hku1"
    if not (d / "times.txt").is_file():
        pytest.skip(f"HKU keyframes not found at {d} (set CRMAP_DATA)")
    args = [str(crmap_tool), "exchange-sim", "--data", "hku", "--data-dir", str(d.parent), "--robots", "2",
            "--payload-bytes", "1344", "--rate-hz", "100", "--loss", "0.25", "--repeats", "3", "--voxel-size", "0.4",
            "--every", "20", "--json"]
    j = json.loads(subprocess.run(args, check=True, capture_output=True, text=True).stdout)
    assert j["scans"] == 16 and len(j["per_robot"]) == 2
    assert j["scans_sent_as_scans"] == 0  # 3-D keyframes always travel as voxel evidence
    assert j["duplicate_applications"] == 0 and j["forged_applied"] == 0
    assert j["factors_unsent"] == 0 and j["packets_applied_fraction"] >= 0.95  # 1 - 0.25^3 = 98.4 % expected
    assert j["mae_vs_joint"] < 0.05 and 0 < j["bytes_per_voxel_update"] < 1.0
    bad = subprocess.run(args[:-1] + ["--mode", "scan"], capture_output=True, text=True)
    assert bad.returncode == 1 and "3-D keyframes" in bad.stderr
