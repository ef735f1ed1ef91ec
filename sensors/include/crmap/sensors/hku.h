// The HKU LiDAR keyframe sequence of ../shared/data/lidar3d_hku1 (FAST-LIO2 + SC-PGO keyframes of a
// Livox Avia): scans in the body (IMU) frame, body → world poses as KITTI-style 3×4 rows.
#pragma once

#include <string>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/sensors/frame.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/pcd.h"

namespace crmap {
namespace sensors {

struct LidarKeyframe {
    std::string scan_path;  ///< Scans/NNNNNN.pcd
    Pose T_world_body;      ///< body (IMU) → world
    Vec3 origin_world;      ///< the LiDAR's origin: T_world_body applied to the LiDAR-in-IMU extrinsic
    double time_s = 0.0;    ///< UNIX time of the keyframe
};

class HkuSequence {
public:
    /// The LiDAR origin in the body frame (fast_lio_config_avia.yaml extrinsic_T; extrinsic R = I).
    static constexpr double kLidarInBody[3] = {0.04165, 0.02326, -0.0284};

    /// The forward model crmap maps these keyframes with (the demo, bench, evaluations and bindings
    /// alike): range σ 3 cm, spurious share 1 %, returns beyond 30 m treated as no-returns carving to 30 m.
    static LidarModel lidar_model();

    /// Reads `dir`/optimized_poses.txt (or odom_poses.txt when use_odometry), `dir`/times.txt and lists
    /// `dir`/Scans. Throws IoError if a file is missing, FormatError naming file and line otherwise.
    static HkuSequence open(const std::string& dir, bool use_odometry = false);

    std::size_t size() const { return keyframes_.size(); }
    const LidarKeyframe& operator[](std::size_t i) const { return keyframes_[i]; }

    /// The points of keyframe i transformed to the world frame (packed float xyz).
    PointCloudXYZ points_world(std::size_t i) const;
    /// Keyframe i as a Points frame through lidar_model(): the world points, the LiDAR's pose (the body's
    /// rotation, the extrinsic being a translation) and the keyframe's time.
    SensorFrame frame(std::size_t i) const;

private:
    std::vector<LidarKeyframe> keyframes_;
};

/// Reads a pose file of 3×4 row-major [R | t] rows, one per line. Throws FormatError naming the line.
std::vector<Pose> read_kitti_poses(const std::string& path);

}  // namespace sensors
}  // namespace crmap
