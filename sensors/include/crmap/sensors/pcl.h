// PCL adapters: integrate a pcl::PointCloud where a robot holds its clouds, and export a map's voxels as
// a pcl::PointCloud. Header-only templates for programs that use PCL (1.13, Debian libpcl-dev): they
// include this header and link PCL themselves (find_package(crmap COMPONENTS pcl) gives crmap::pcl,
// which carries PCL's include directories and libraries). crmap's own library needs no PCL for these.
//
// Eigen alignment: PCL's point types and clouds hold Eigen members, so a program must be compiled with
// the same vector-alignment flags as the PCL it links (Debian's: the x86-64 baseline, no -march=native
// or -mavx); PCL's own documentation gives the same rule.
#pragma once

#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/register_point_struct.h>

#include <cstddef>
#include <cstdint>
#include <string>
#include <type_traits>
#include <vector>

#include "crmap/errors.h"
#include "crmap/geometry.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/export.h"
#include "crmap/sensors/lidar.h"

// PCL_ADD_POINT4D and PCL_ADD_RGB declare anonymous structs inside anonymous unions, which Clang's
// -Wpedantic reports where they expand (GCC stays quiet about macros from system headers).
#if defined(__clang__)
#pragma clang diagnostic push
#pragma clang diagnostic ignored "-Wgnu-anonymous-struct"
#pragma clang diagnostic ignored "-Wnested-anon-types"
#endif

namespace crmap {

/// A stored voxel as a PCL point: its centre x, y, z (world frame, m), mean occupancy, standard
/// deviation σ of its belief and planner state (VoxelState as 0 unknown, 1 free, 2 occupied). Registered
/// with PCL, so pcl::io writes the fields x y z mean std state.
struct EIGEN_ALIGN16 PointCrm {
    PCL_ADD_POINT4D;  // x, y, z and a padding float (data[4])
    float mean;
    float std;
    std::uint8_t state;
    PCL_MAKE_ALIGNED_OPERATOR_NEW
};

/// PointCrm with a colour (PCL's packed rgb: PLY writers write it as red, green, blue).
struct EIGEN_ALIGN16 PointCrmRgb {
    PCL_ADD_POINT4D;
    PCL_ADD_RGB;
    float mean;
    float std;
    std::uint8_t state;
    PCL_MAKE_ALIGNED_OPERATOR_NEW
};

}  // namespace crmap

#if defined(__clang__)
#pragma clang diagnostic pop
#endif

POINT_CLOUD_REGISTER_POINT_STRUCT(crmap::PointCrm,
                                  (float, x, x)(float, y, y)(float, z, z)(float, mean, mean)(float, std, std)(std::uint8_t, state, state))
POINT_CLOUD_REGISTER_POINT_STRUCT(crmap::PointCrmRgb, (float, x, x)(float, y, y)(float, z, z)(float, rgb, rgb)(float, mean, mean)(
                                                          float, std, std)(std::uint8_t, state, state))

namespace crmap {
namespace sensors {

namespace detail {

template <class P, class = void>
struct HasXyz : std::false_type {};
template <class P>
struct HasXyz<P, std::void_t<decltype(std::declval<const P&>().x), decltype(std::declval<const P&>().y),
                             decltype(std::declval<const P&>().z)>> : std::true_type {};

template <class P>
constexpr bool xyz_float_rows() {
    if constexpr (std::is_standard_layout_v<P> && std::is_same_v<std::remove_cv_t<decltype(P::x)>, float> &&
                  std::is_same_v<std::remove_cv_t<decltype(P::y)>, float> && std::is_same_v<std::remove_cv_t<decltype(P::z)>, float>) {
        return offsetof(P, x) == 0 && offsetof(P, y) == sizeof(float) && offsetof(P, z) == 2 * sizeof(float) &&
               sizeof(P) % sizeof(float) == 0;
    } else {
        return false;
    }
}

}  // namespace detail

/// Whether a cloud of PointT is read in place, without a copy: x, y, z are the first three floats of a
/// standard-layout PointT whose size is a whole number of floats (PCL's PointXYZ, PointXYZI,
/// PointXYZRGB, PointNormal ... : 4 or 8 floats a point). Other point types are copied once.
template <class PointT>
inline constexpr bool cloud_read_in_place_v = detail::xyz_float_rows<PointT>();

/// A PointSpan over the cloud's own memory, a row of sizeof(PointT) / sizeof(float) floats per point.
/// Only for point types read in place (compile-time check). The cloud must outlive the span.
template <class PointT>
PointSpan point_span(const pcl::PointCloud<PointT>& cloud) {
    static_assert(cloud_read_in_place_v<PointT>, "point_span: x, y, z are not the first three floats of this point type");
    return PointSpan(reinterpret_cast<const float*>(cloud.points.data()), cloud.points.size(), sizeof(PointT) / sizeof(float));
}

/// How integrate_cloud places a cloud (T_world_cloud is the pose of the cloud's frame in the world).
enum class CloudViewpoint : std::uint8_t {
    /// The points are in the sensor frame, the sensor at that frame's origin; the cloud's
    /// sensor_origin_ and sensor_orientation_ are not read.
    Ignore = 0,
    /// The cloud's sensor_origin_ / sensor_orientation_ are the sensor's pose in the cloud frame
    /// (T_cloud_sensor) and the points are in the sensor frame, as PCLVisualizer draws them
    /// (R · p + t): the scan is taken at T_world_cloud · T_cloud_sensor.
    SensorPose = 1,
    /// The points are in the cloud frame and sensor_origin_ is where the sensor was in that frame (as
    /// pcl::NormalEstimation reads it for its viewpoint); sensor_orientation_ is not read.
    SensorOrigin = 2,
};

/// The pose T_cloud_sensor a cloud's sensor_origin_ (x, y, z; w ignored) and sensor_orientation_ (a
/// quaternion, normalised) hold. Throws ConfigError if they are not finite or the quaternion is zero.
template <class PointT>
Pose viewpoint_pose(const pcl::PointCloud<PointT>& cloud) {
    const auto& o = cloud.sensor_origin_;
    const auto& q = cloud.sensor_orientation_;
    return pose_from_quaternion({double(o[0]), double(o[1]), double(o[2])}, double(q.w()), double(q.x()), double(q.y()),
                                double(q.z()));
}

/// Integrates one cloud of any PCL point type with fields x, y, z (metres), taken at T_world_cloud,
/// with the forward model `model` (crm.md §2–§4), placed as `viewpoint` says. Non-finite points
/// (NaN in organised or non-dense clouds) are skipped and counted in the stats. The points are read in
/// place when cloud_read_in_place_v<PointT> and the frame needs no move (Ignore, SensorPose, SensorOrigin
/// at an identity T_world_cloud), else copied once. Throws ConfigError if the pose, the viewpoint or the
/// model is invalid, as integrate_scan does; an empty cloud integrates nothing.
template <class PointT>
IntegrationStats integrate_cloud(Integrator& integrator, const pcl::PointCloud<PointT>& cloud, const Pose& T_given,
                                 const LidarModel& model, CloudViewpoint viewpoint = CloudViewpoint::Ignore) {
    static_assert(detail::HasXyz<PointT>::value, "integrate_cloud: the point type has no x, y, z fields");
    if (viewpoint != CloudViewpoint::Ignore && viewpoint != CloudViewpoint::SensorPose && viewpoint != CloudViewpoint::SensorOrigin)
        throw ConfigError("integrate_cloud: viewpoint must be Ignore, SensorPose or SensorOrigin, got " +
                          std::to_string(int(viewpoint)));
    const Pose T_world_cloud = T_given.orthonormalized("T_world_cloud");  // within the pose tolerance: its nearest rotation
    auto copy = [&cloud](const Pose* T) {
        std::vector<double> xyz;
        xyz.reserve(cloud.points.size() * 3);
        for (const PointT& p : cloud.points) {
            const Vec3 v{double(p.x), double(p.y), double(p.z)};
            const Vec3 w = T ? T->apply(v) : v;
            xyz.insert(xyz.end(), {w.x, w.y, w.z});
        }
        return xyz;
    };
    if (viewpoint == CloudViewpoint::SensorOrigin) {
        const Vec3 origin_world = T_world_cloud.apply(viewpoint_pose(cloud).t);
        const bool identity = T_world_cloud.R == Pose{}.R && T_world_cloud.t.x == 0 && T_world_cloud.t.y == 0 && T_world_cloud.t.z == 0;
        if constexpr (cloud_read_in_place_v<PointT>)
            if (identity) return integrate_points(integrator, point_span(cloud), origin_world, model);
        const std::vector<double> world = copy(identity ? nullptr : &T_world_cloud);
        return integrate_points(integrator, PointSpan(world.data(), world.size() / 3), origin_world, model);
    }
    const Pose T_world_sensor =
        viewpoint == CloudViewpoint::SensorPose ? T_world_cloud.compose(viewpoint_pose(cloud)) : T_world_cloud;
    if constexpr (cloud_read_in_place_v<PointT>) {
        return integrate_scan(integrator, point_span(cloud), T_world_sensor, model);
    } else {
        const std::vector<double> sensor = copy(nullptr);
        return integrate_scan(integrator, PointSpan(sensor.data(), sensor.size() / 3), T_world_sensor, model);
    }
}

namespace detail {

template <class PointT, class Fill>
pcl::PointCloud<PointT> voxel_cloud(const Map& map, const ExportOptions& options, ExportStats* stats, Fill fill) {
    const StateThresholds thresholds = options.thresholds ? *options.thresholds : map.options().state;
    thresholds.validate();
    pcl::PointCloud<PointT> cloud;
    cloud.points.reserve(map.num_voxels());
    std::size_t skipped = 0;
    map.for_each_voxel([&](const VoxelView& v) {
        const VoxelState state = map.classify(v.belief, v.std, thresholds);
        if (options.voxels == ExportVoxels::Known && state == VoxelState::Unknown) {
            ++skipped;
            return;
        }
        const Vec3 c = map.center_of(v.index);
        PointT p;
        p.x = float(c.x);
        p.y = float(c.y);
        p.z = float(c.z);
        p.data[3] = 1.0f;
        p.mean = v.mean;
        p.std = v.std;
        p.state = std::uint8_t(state);
        fill(p);
        cloud.points.push_back(p);
    });
    cloud.width = std::uint32_t(cloud.points.size());
    cloud.height = 1;
    cloud.is_dense = true;
    if (stats) *stats = ExportStats{cloud.points.size(), skipped};
    return cloud;
}

}  // namespace detail

/// The map's stored voxels (options.voxels: all, or only those not unknown under options.thresholds,
/// else the map's own) as a cloud of voxel centres with mean, std and state, in for_each_voxel's order.
/// *stats, when given, receives the counts. Throws ConfigError if the thresholds are invalid.
inline pcl::PointCloud<PointCrm> to_pcl_cloud(const Map& map, const ExportOptions& options = ExportOptions{},
                                              ExportStats* stats = nullptr) {
    return detail::voxel_cloud<PointCrm>(map, options, stats, [](PointCrm&) {});
}

/// to_pcl_cloud with a colour per voxel: viridis of options.color (export_color_position: mean over
/// 0..1, or std over 0..the map's prior σ).
inline pcl::PointCloud<PointCrmRgb> to_pcl_cloud_rgb(const Map& map, const ExportOptions& options = ExportOptions{},
                                                     ExportStats* stats = nullptr) {
    const float prior_std = map.prior_std();
    return detail::voxel_cloud<PointCrmRgb>(map, options, stats, [&](PointCrmRgb& p) {
        const auto rgb = viridis_rgb(export_color_position(options.color, p.mean, p.std, prior_std));
        p.r = rgb[0];
        p.g = rgb[1];
        p.b = rgb[2];
        p.a = 255;
    });
}

}  // namespace sensors
}  // namespace crmap
