// Readers of the real data sets and file formats crmap maps from (../shared/data/README.md). Every
// reader rejects malformed input with the file and the line or byte offset and what was expected
// (IoError when a file cannot be read, FormatError otherwise), and returns nothing partial.
#pragma once

#include <string>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/frame.h"
#include "crmap/sensors/image.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/limits.h"
#include "crmap/sensors/pcd.h"

namespace crmap {
namespace sensors {

/// Rotation of a unit quaternion (w, x, y, z); normalised first. Throws ConfigError if it is zero or
/// not finite.
Pose pose_from_quaternion(const Vec3& t, double qw, double qx, double qy, double qz);

/// Plain text points, one "x y z" per line ('#' comments allowed), metres; a path ending in .bz2 or
/// .gz is decompressed (OctoMap's scan.dat.bz2) up to `limits` (CapacityError past them).
PointCloudXYZ read_xyz(const std::string& path, const InflateLimits& limits = InflateLimits{});

/// The x, y, z of every vertex of a PLY file (ascii or binary, any other properties and elements
/// skipped), through PCL's PLY reader (pcl::io::loadPLYFile); available when crmap was built with PCL,
/// otherwise it throws BackendError. Before PCL sees the file, its header is checked: an element count
/// whose records the bytes after the header cannot hold is a FormatError naming the file, the element
/// and the sizes, so a hostile header never makes PCL allocate more than a small multiple of the file.
/// Throws IoError if the file cannot be read, FormatError (naming the file) if it has no vertex element
/// with x, y and z or PCL rejects it.
PointCloudXYZ read_ply(const std::string& path);

/// One node of an OctoMap ScanGraph: a scan in its sensor frame and the sensor's pose.
struct ScanNode {
    PointCloudXYZ points_sensor;
    Pose T_world_sensor;
    unsigned id = 0;
    /// The node as a Points frame through `lidar` (the scan transformed to the world frame).
    SensorFrame frame(const LidarModel& lidar) const;
};

/// Reads an OctoMap ScanGraph (.graph, little-endian; edges are read and ignored).
std::vector<ScanNode> read_scan_graph(const std::string& path);

/// One FLASER line of a CARMEN log: a planar scan, beam angles from −90° in steps of 1° (180/181 beams)
/// or 0.5° (360/361 beams), taken at the (corrected) laser pose.
struct CarmenScan {
    std::vector<double> ranges_m;
    double x_m = 0, y_m = 0, theta_rad = 0;
    double time_s = 0;
    double angle_step_rad = 0;  ///< first beam at −π/2
    /// The beams as world points in the plane z = 0; beams at or beyond `no_return_at_m` (the laser's
    /// maximum reading, e.g. 81.83 m for the Intel log) are placed just beyond `max_range_m` along their
    /// beam so that a LidarModel with that max range treats them as no-returns (planar_scan_points_world).
    std::vector<double> points_world(double no_return_at_m, double max_range_m) const;
    Vec3 origin_world() const { return {x_m, y_m, 0.0}; }
    /// The scan as a Points frame through `lidar` (points_world(no_return_at_m, lidar.max_range_m), the
    /// laser's planar pose, the scan's time).
    SensorFrame frame(const LidarModel& lidar, double no_return_at_m = kNoReturnAtM) const;

    /// Readings at or beyond this are the lasers' no-returns (the SICK scanners of these logs report
    /// 81.83 m, Intel, and 81.91 m, fr079, where nothing returned).
    static constexpr double kNoReturnAtM = 81.0;
    /// The forward model `crmap map --format carmen` maps these logs with: range σ 5 cm, spurious share
    /// 2 %, returns to 40 m (no-return beams carve to 40 m).
    static LidarModel lidar_model();
    /// The tighter model the exchange simulation and the pose-uncertainty experiment measure these logs
    /// with: range σ 3 cm, LidarModel's default spurious share, returns to 20 m
    /// (the indoor rooms and corridors of the logs lie within it; no-return beams carve to 20 m).
    static LidarModel simulation_lidar_model();
};

/// Reads the FLASER lines of a CARMEN log (plain, .gz or .bz2; decompressed up to `limits`, past which
/// it is a CapacityError); other message types are skipped. A file without any FLASER line is a
/// FormatError naming it.
std::vector<CarmenScan> read_carmen(const std::string& path, const InflateLimits& limits = InflateLimits{});

/// The TUM RGB-D frames whose depth image is present, with the colour camera's pose (mocap).
struct TumFrame {
    std::string depth_path;
    double time_s = 0;
    Pose T_world_camera;
};

struct TumSequence {
    std::vector<TumFrame> frames;
    /// Intrinsics of the freiburg2 Kinect as published with the data set (fx = fy = 525, cx = 319.5,
    /// cy = 239.5); depth PNG values / 5000 are metres.
    PinholeIntrinsics intrinsics{525.0, 525.0, 319.5, 239.5};
    double depth_scale = 1.0 / 5000.0;
    /// The depth camera's forward model (crmap maps depth as disparity, StereoModel): the Kinect v1's
    /// f = 525 px and b = 7.5 cm, disparity σ 0.2 px, depths 0.5–6 m (nearer or farther readings of this
    /// sensor are not trusted), spurious share 1 %.
    static StereoModel depth_model();

    /// Reads `dir`/my_association.txt (rgb depth tx ty tz qx qy qz qw) and keeps the rows whose depth
    /// image exists in `dir`.
    static TumSequence open(const std::string& dir, const std::string& association = "my_association.txt");
    /// The depth image of frame i in metres (0 where invalid).
    FloatImage depth_m(std::size_t i) const;
    /// Frame i as a DepthImage frame through depth_model() at every pixel (DepthImageOptions{}).
    SensorFrame frame(std::size_t i) const;
};

/// One Middlebury 2014 scene: calibration, ground-truth disparity of the left view (inf = unknown),
/// the non-occluded mask and the image pair's paths.
struct MiddleburyScene {
    std::string dir;
    StereoCalibration calib;
    FloatImage disparity_gt;
    PngImage mask_nonoccluded;  ///< 255 where the pixel is visible in both views
    std::string left_path, right_path;
    static MiddleburyScene open(const std::string& dir);
    /// The forward model of an SGBM disparity of this scene (match_stereo_sgbm) for depths up to
    /// `max_range_m`: the calibration's f and b, disparity σ 0.3 px and spurious share 10 %, as `crmap
    /// experiment stereo` measured SGBM against the ground truth on these scenes (σ 0.27–0.33 px, 6–15 %
    /// outliers), nearest depth 0.5 m.
    StereoModel sgbm_model(double max_range_m) const;
    /// A disparity image of the left view (SGBM's or disparity_gt) as a DisparityImage frame at the
    /// identity pose through `model` (integration takes the focal length and baseline from the calibration).
    SensorFrame frame(const FloatImage& disparity_px, const StereoModel& model) const;
};

}  // namespace sensors
}  // namespace crmap
