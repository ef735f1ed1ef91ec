"""crmap: confidence-rich 3D mapping (CRM) on OpenVDB.

Every voxel keeps a belief over its occupancy level m in [0, 1] (a histogram of `levels` masses), so it
reports a mean *and* a standard deviation. See README.md and docs/model.md for the model.

    m = crmap.Map(voxel_size_m=0.1, levels=50)
    lidar = crmap.LidarModel(sigma_m=0.03, max_range_m=30.0, spurious_rate=0.01)
    m.integrate_points(points_world, origin_world, lidar, backend="sequential")  # (N,3), (3,)
    integ = crmap.Integrator(m, backend="cpu")  # or "opencl", "auto"; set up once, reused
    integ.integrate_points(points_world, origin_world, lidar)
    m.integrate_scan(points_sensor, T_world_sensor, lidar)                      # (N,3), (4,4)
    m.integrate_scan(points_sensor, T_world_sensor, lidar, pose_covariance=C)   # C: (3,3) x,y,θ or (6,6)
    for frame in crmap.Dataset("hku", "lidar3d_hku1"):  # any of crmap.DATASET_FORMATS, its own model
        integ.integrate_frame(frame)
    m.mean(xyz), m.std(xyz), m.belief(xyz), m.state(xyz)
    m.save("map.vdb"); crmap.Map.load("map.vdb")                                # str, bytes or pathlib paths
    T = crmap.pose_from_quaternion([x, y, z], [qx, qy, qz, qw])                  # order="xyzw" or "wxyz"

Sharing a map over a lossy link (docs/exchange.md): a DeltaSender taps one robot's Integrator, a
DeltaReceiver applies the packets into a teammate's map, each packet at most once.

    key = crmap.team_key_from_passphrase("team")                                 # or 32 random bytes
    sender = crmap.DeltaSender(integ, key, origin=1, payload_bytes=250)
    receiver = crmap.DeltaReceiver(integ_b, key, own_origin=2, team=[1])
    link = crmap.LossyChannel(loss=0.3, repeats=3, seed=1)
    for p in sender.poll(now_s=t): link.send(p, now_s=t)
    receiver.receive_and_apply(link.receive(now_s=t))                             # each packet at most once

A Map may be shared between threads: queries and saves run concurrently, an integration holds the map
alone (the others wait, with the GIL released). See docs/threading.md.
"""
from ._crmap import (  # noqa: F401
    BackendError,
    CapacityError,
    DATASET_FORMATS,
    Dataset,
    MiddleburyScene,
    SensorFrame,
    StereoCalibration,
    StereoModel,
    TumSequence,
    export_bt,
    find_veiling_points,
    import_bt,
    match_stereo_sgbm,
    pose_sample_count,
    read_carmen,
    read_kitti_poses,
    read_pcd,
    read_pfm,
    read_png,
    read_scan_graph,
    read_xyz,
    ConfigError,
    DeltaReceiver,
    DeltaSender,
    Error,
    FormatError,
    FREE,
    IntegrationStats,
    Integrator,
    IoError,
    LidarModel,
    LossyChannel,
    Map,
    OCCUPIED,
    HKU_LIDAR_IN_BODY,
    UNKNOWN,
    __version__,
    team_key_from_passphrase,
)
from .transforms import pose_from_quaternion, pose_from_rpy, quaternion_from_pose  # noqa: F401

__all__ = [
    "Map",
    "StereoModel",
    "StereoCalibration",
    "TumSequence",
    "MiddleburyScene",
    "Dataset",
    "DATASET_FORMATS",
    "SensorFrame",
    "read_pcd",
    "read_xyz",
    "read_kitti_poses",
    "read_scan_graph",
    "read_carmen",
    "pose_sample_count",
    "read_png",
    "read_pfm",
    "match_stereo_sgbm",
    "find_veiling_points",
    "import_bt",
    "export_bt",
    "LidarModel",
    "IntegrationStats",
    "Integrator",
    "UNKNOWN",
    "FREE",
    "OCCUPIED",
    "HKU_LIDAR_IN_BODY",
    "DeltaSender",
    "DeltaReceiver",
    "LossyChannel",
    "team_key_from_passphrase",
    "Error",
    "ConfigError",
    "IoError",
    "FormatError",
    "BackendError",
    "CapacityError",
    "pose_from_quaternion",
    "quaternion_from_pose",
    "pose_from_rpy",
    "__version__",
]
