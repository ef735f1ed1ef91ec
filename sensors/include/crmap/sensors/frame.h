// One sensor frame, the shape every data set's reader offers: returns as world points seen from one
// origin, or a depth or disparity image at a camera pose; the sensor's forward model; the time. The map
// command, the demo and the bindings integrate frames through integrate_frame, so no consumer switches on
// a data set's name, and each data set's conventions live once, beside its reader.
#pragma once

#include <cstddef>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/integrator.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/filters.h"
#include "crmap/sensors/image.h"
#include "crmap/sensors/lidar.h"

namespace crmap {
namespace sensors {

/// What a frame holds.
enum class FrameKind {
    Points,          ///< points_world, seen from T_world_sensor.t, through `lidar`
    DepthImage,      ///< image in metres (0 or non-finite: invalid), `intrinsics`, through `stereo`
    DisparityImage,  ///< image in pixels (non-finite or ≤ 0: invalid), `calibration`, through `stereo`
};

struct SensorFrame {
    FrameKind kind = FrameKind::Points;
    std::string source;           ///< the file or folder the frame was read from (for messages)
    double time_s = 0.0;          ///< the data set's time stamp; data sets without times number frames 0, 1, …
    Pose T_world_sensor;          ///< the sensor's pose; its translation is every ray's origin
    std::vector<double> points_world;  ///< Points: packed x y z in the world frame (m)
    LidarModel lidar;             ///< Points: the range sensor's forward model
    FloatImage image;             ///< DepthImage (m) or DisparityImage (px)
    PinholeIntrinsics intrinsics; ///< DepthImage: the depth camera
    StereoCalibration calibration;///< DisparityImage: the rectified pair (its f and b override the model's)
    StereoModel stereo;           ///< DepthImage, DisparityImage: the camera's forward model
    DepthImageOptions image_options;  ///< DepthImage, DisparityImage: pixel stride, invalid pixels

    std::size_t num_points() const { return points_world.size() / 3; }
};

/// Filters applied to a Points frame before integration (opt-in).
struct FrameFilters {
    bool remove_veiling = false;  ///< drop veiling returns (filters.h), judged in the sensor's own frame
    VeilingFilterOptions veiling;
};

/// Integrates one frame through its frontend: integrate_points for Points, integrate_depth_image or
/// integrate_disparity_image for images; a Points frame without points integrates nothing. Throws what
/// those throw (ConfigError for an invalid model).
IntegrationStats integrate_frame(Integrator& integrator, const SensorFrame& frame, const FrameFilters& filters = {});

/// A Points frame of world points seen from `origin_world` (a file of points with a known viewpoint).
SensorFrame points_frame(std::vector<double> points_world, const Vec3& origin_world, const LidarModel& lidar,
                         std::string source = {});

/// A data set as frames read one at a time, in order: size() frames, frame(i) reads the i-th (throwing
/// what its reader throws).
struct FrameSource {
    std::string name;  ///< the data set (its format and first input)
    std::size_t size = 0;
    std::function<SensorFrame(std::size_t)> frame;
};

/// What to open and how to model it. A model left empty is the data set's own (HkuSequence::lidar_model,
/// CarmenScan::lidar_model, TumSequence::depth_model, MiddleburyScene::sgbm_model; LidarModel{} for point
/// files and scan graphs).
struct DatasetSpec {
    /// hku (a lidar3d_hku1 folder), pcd, xyz, ply (point files, one frame each), graph (an OctoMap
    /// ScanGraph), carmen (a CARMEN log), tum (a TUM RGB-D folder), middlebury (a scene folder).
    std::string format;
    std::vector<std::string> inputs;
    std::optional<LidarModel> lidar;     ///< hku, pcd, xyz, ply, graph, carmen
    std::optional<double> carmen_no_return_at_m;  ///< carmen: readings at or beyond are no-returns (empty: CarmenScan::kNoReturnAtM)
    std::optional<StereoModel> stereo;   ///< tum; middlebury (its focal length and baseline are the scene's)
    DepthImageOptions image;             ///< tum, middlebury
    bool middlebury_sgbm = true;         ///< middlebury: SGBM disparity of the pair (needs OpenCV), else the ground truth
    double middlebury_max_range_m = 4.0; ///< middlebury: the model's max range when `stereo` is empty
    Vec3 cloud_origin_world;             ///< pcd, xyz, ply: the viewpoint the files' world points were seen from
};

/// The formats open_dataset reads, as spelled in DatasetSpec::format.
const std::vector<std::string>& dataset_formats();

/// Opens a data set. Checks the number and kind (file or folder) of the inputs the format reads and
/// throws ConfigError naming them; reading errors are the readers' (IoError, FormatError), raised here for
/// what the format reads up front (logs, graphs, pose lists) and by frame(i) for the rest.
FrameSource open_dataset(const DatasetSpec& spec);

}  // namespace sensors
}  // namespace crmap
