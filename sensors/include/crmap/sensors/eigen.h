// Eigen at the sensors' API boundary: a pose covariance from an Eigen matrix and back. Header-only;
// crmap/eigen.h (poses, point matrices) comes with it.
//
//     Eigen::Matrix<double, 6, 6> Sigma = ...;  // (x, y, z) m in the world frame, (rx, ry, rz) rad in the sensor frame
//     crmap::sensors::integrate_scan(integrator, cloud, crmap::to_pose(T), lidar, crmap::sensors::to_pose_covariance(Sigma));
#pragma once

#include <Eigen/Core>
#include <string>

#include "crmap/eigen.h"
#include "crmap/errors.h"
#include "crmap/sensors/pose_uncertainty.h"

namespace crmap {
namespace sensors {

namespace detail {

// Copies a float or double matrix of the given size into row-major doubles, naming the shape
// expected in the error.
template <int N, class Derived>
Eigen::Matrix<double, N, N, Eigen::RowMajor> square_matrix(const Eigen::MatrixBase<Derived>& m, const char* what) {
    static_assert(Derived::RowsAtCompileTime == Eigen::Dynamic || Derived::RowsAtCompileTime == N, "wrong row count");
    static_assert(Derived::ColsAtCompileTime == Eigen::Dynamic || Derived::ColsAtCompileTime == N, "wrong column count");
    if (m.rows() != N || m.cols() != N)
        throw ConfigError(std::string(what) + ": expected a " + std::to_string(N) + "×" + std::to_string(N) +
                          " matrix, got " + std::to_string(m.rows()) + "×" + std::to_string(m.cols()));
    return m.template cast<double>();
}

}  // namespace detail

/// A full pose covariance from a 6×6 matrix over (x, y, z) in metres (world frame) and the rotation
/// vector (rx, ry, rz) in radians (sensor frame), as PoseCovariance::full: throws ConfigError unless
/// finite, symmetric and positive semi-definite.
template <class Derived>
PoseCovariance to_pose_covariance(const Eigen::MatrixBase<Derived>& cov6x6) {
    const auto m = detail::square_matrix<6>(cov6x6, "pose covariance");
    return PoseCovariance::full(m.data());
}

/// A planar pose covariance from a 3×3 matrix over (x, y, θ), as PoseCovariance::planar_xy_theta.
template <class Derived>
PoseCovariance to_planar_pose_covariance(const Eigen::MatrixBase<Derived>& cov3x3) {
    const auto m = detail::square_matrix<3>(cov3x3, "planar pose covariance");
    return PoseCovariance::planar_xy_theta(m.data());
}

/// The covariance as its 6×6 matrix (a planar one with x, y and θ in the x, y and rz slots).
inline Eigen::Matrix<double, 6, 6> to_matrix6(const PoseCovariance& covariance) {
    return Eigen::Map<const Eigen::Matrix<double, 6, 6, Eigen::RowMajor>>(covariance.cov.data());
}

}  // namespace sensors
}  // namespace crmap
