// The readers' parsers, from bytes already in memory (internal: for the readers and the fuzz targets).
// `name` stands for the file in error messages.
#pragma once

#include <string>
#include <vector>

#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/image.h"
#include "crmap/sensors/limits.h"
#include "crmap/sensors/pcd.h"

namespace crmap {
namespace sensors {
namespace detail {

PointCloudXYZ parse_pcd(const std::string& bytes, const std::string& name, const InflateLimits& limits = InflateLimits{});
PngImage parse_png(const std::string& bytes, const std::string& name);
FloatImage parse_pfm(const std::string& bytes, const std::string& name);
PointCloudXYZ parse_xyz(const std::string& text, const std::string& name);
std::vector<ScanNode> parse_scan_graph(const std::string& bytes, const std::string& name);
std::vector<CarmenScan> parse_carmen(const std::string& text, const std::string& name);
StereoCalibration parse_middlebury_calib(const std::string& text, const std::string& name);
std::vector<Pose> parse_kitti_poses(const std::string& text, const std::string& name);
/// Every row of a TUM association file, depth paths under `dir` (whether or not they exist).
std::vector<TumFrame> parse_tum_association(const std::string& text, const std::string& name, const std::string& dir);

}  // namespace detail
}  // namespace sensors
}  // namespace crmap
