#include "crmap/sensors/hku.h"

#include <cmath>
#include <cstdio>
#include <sstream>
#include <sys/stat.h>

#include "crmap/errors.h"
#include "crmap/sensors/parse.h"
#include "text_parse.h"

namespace crmap {
namespace sensors {

namespace {

bool is_file(const std::string& path) {
    struct stat st;
    return ::stat(path.c_str(), &st) == 0 && S_ISREG(st.st_mode);
}

std::vector<double> read_times(const std::string& path) {
    std::istringstream in(detail::read_whole_file(path));
    std::vector<double> times;
    std::string line;
    std::size_t line_no = 0;
    while (std::getline(in, line)) {
        ++line_no;
        const auto tok = detail::split_ws(line);
        if (tok.empty()) continue;
        double t;
        if (tok.size() != 1 || !detail::parse_double(tok[0], &t) || !std::isfinite(t))
            throw FormatError(path + ":" + std::to_string(line_no) + ": expected one finite time in seconds");
        times.push_back(t);
    }
    return times;
}

}  // namespace

std::vector<Pose> parse_kitti_poses(const std::string& text, const std::string& name) {
    std::istringstream in(text);
    std::vector<Pose> poses;
    std::string line;
    std::size_t line_no = 0;
    while (std::getline(in, line)) {
        ++line_no;
        const auto tok = detail::split_ws(line);
        if (tok.empty()) continue;
        const std::string where = name + ":" + std::to_string(line_no);
        if (tok.size() != 12) throw FormatError(where + ": expected 12 numbers (3x4 [R|t]), found " + std::to_string(tok.size()));
        double m[12];
        for (int i = 0; i < 12; ++i)
            if (!detail::parse_double(tok[std::size_t(i)], &m[i])) throw FormatError(where + ": '" + detail::quoted_text(tok[std::size_t(i)]) + "' is not a number");
        try {
            poses.push_back(Pose::from_matrix3x4(m, "pose"));
        } catch (const ConfigError& e) {
            throw FormatError(where + ": " + e.what());
        }
    }
    return poses;
}

std::vector<Pose> read_kitti_poses(const std::string& path) {
    return parse_kitti_poses(detail::read_whole_file(path), path);
}

LidarModel HkuSequence::lidar_model() {
    LidarModel model;
    model.sigma_m = 0.03;
    model.sigma_per_m = 0.0;
    model.max_range_m = 30.0;
    model.spurious_rate = 0.01;
    return model;
}

HkuSequence HkuSequence::open(const std::string& dir, bool use_odometry) {
    const std::string pose_path = dir + (use_odometry ? "/odom_poses.txt" : "/optimized_poses.txt");
    const auto poses = read_kitti_poses(pose_path);
    const auto times = read_times(dir + "/times.txt");
    if (times.size() != poses.size())
        throw FormatError(dir + "/times.txt: " + std::to_string(times.size()) + " times for " + std::to_string(poses.size()) +
                          " poses in " + pose_path);
    HkuSequence seq;
    for (std::size_t i = 0; i < poses.size(); ++i) {
        char name[32];
        std::snprintf(name, sizeof name, "/Scans/%06zu.pcd", i);
        LidarKeyframe k;
        k.scan_path = dir + name;
        if (!is_file(k.scan_path)) throw IoError(k.scan_path + ": missing scan for pose line " + std::to_string(i + 1));
        k.T_world_body = poses[i];
        k.origin_world = poses[i].apply({kLidarInBody[0], kLidarInBody[1], kLidarInBody[2]});
        k.time_s = times[i];
        seq.keyframes_.push_back(k);
    }
    return seq;
}

PointCloudXYZ HkuSequence::points_world(std::size_t i) const {
    PointCloudXYZ cloud = read_pcd(keyframes_.at(i).scan_path);
    const Pose& T = keyframes_[i].T_world_body;
    for (std::size_t n = 0; n < cloud.size(); ++n) {
        const Vec3 p = T.apply({cloud.xyz[3 * n], cloud.xyz[3 * n + 1], cloud.xyz[3 * n + 2]});
        cloud.xyz[3 * n] = float(p.x);
        cloud.xyz[3 * n + 1] = float(p.y);
        cloud.xyz[3 * n + 2] = float(p.z);
    }
    return cloud;
}

SensorFrame HkuSequence::frame(std::size_t i) const {
    const PointCloudXYZ cloud = points_world(i);
    SensorFrame f = points_frame(std::vector<double>(cloud.xyz.begin(), cloud.xyz.end()), keyframes_[i].origin_world,
                                 lidar_model(), keyframes_[i].scan_path);
    f.T_world_sensor.R = keyframes_[i].T_world_body.R;
    f.time_s = keyframes_[i].time_s;
    return f;
}

}  // namespace sensors
}  // namespace crmap
