// Eigen at the API boundary: poses and point matrices as Eigen users have them, converted to the
// engine's own types (crmap/geometry.h). Header-only; Eigen (3.3 or later) is a public dependency of
// crmap::crmap.
//
// Points: after this include, every function that takes a PointSpan takes an Eigen N×3 (xyz) or N×4
// (xyz + intensity) float or double matrix directly, without a copy: Matrix, Map, Ref and blocks of
// them, row-major or column-major, with any non-negative strides (PointSpan has a row and a column
// stride). A point cloud stored as columns (3×N, Eigen's usual Matrix3Xd) is passed as M.transpose(),
// which is a view too. An expression that is not stored (A * B, M.cast<float>()) does not convert:
// evaluate it into a matrix first. The view points into the matrix, so a matrix converted while it
// is a temporary is valid only within the full expression (as for std::string_view).
//
// Poses: to_pose builds a Pose from an Eigen::Isometry3d / Affine3d (any Transform in 3-D, float or
// double) or a 4×4 / 3×4 matrix, with Pose::from_matrix4's checks and its orthonormalisation (a
// rotation within Pose::kMaxRotationDeviation becomes the nearest rotation). This conversion is
// explicit, not implicit: it validates, can throw an error that names the parameter, and Pose stays
// an aggregate.
//
//     #include <crmap/eigen.h>
//     Eigen::Matrix<float, Eigen::Dynamic, 4, Eigen::RowMajor> cloud = ...;  // x y z intensity
//     Eigen::Isometry3d T_world_sensor = ...;
//     crmap::sensors::integrate_scan(integrator, cloud, crmap::to_pose(T_world_sensor, "T_world_sensor"), lidar);
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstddef>
#include <string>
#include <type_traits>

#include "crmap/errors.h"
#include "crmap/geometry.h"

namespace crmap {

/// The view of an Eigen N×3 or N×4 float or double matrix stored in memory (Matrix, Map, Ref, a block
/// or transpose of one), coordinate c of point i at data() + i · rowStride() + c · colStride(); a 4th
/// column (intensity) is ignored. A non-float/double scalar, an unstored expression or a fixed column
/// count other than 3 or 4 fails to compile; a dynamic column count other than 3 or 4, or a negative
/// stride, throws ConfigError. This is the hook behind PointSpan's implicit conversion.
template <class Derived>
PointSpan point_span_of(PointSpanAdapter, const Eigen::DenseBase<Derived>& points) {
    using Scalar = typename Derived::Scalar;
    constexpr bool real = std::is_same<Scalar, float>::value || std::is_same<Scalar, double>::value;
    constexpr bool stored = (int(Derived::Flags) & Eigen::DirectAccessBit) != 0;
    constexpr int cols = Derived::ColsAtCompileTime;
    constexpr bool shape = cols == Eigen::Dynamic || cols == 3 || cols == 4;
    static_assert(real, "crmap::PointSpan: an Eigen point matrix must hold float or double");
    static_assert(stored, "crmap::PointSpan: this Eigen expression is not stored in memory; evaluate it into a matrix first");
    static_assert(shape, "crmap::PointSpan: an Eigen point matrix has 3 columns (xyz) or 4 (xyz + intensity); "
                         "pass a 3×N matrix of column points as M.transpose()");
    if constexpr (real && stored && shape) {
        const Derived& m = points.derived();
        if (m.cols() != 3 && m.cols() != 4)
            throw ConfigError("points: an Eigen point matrix must be N×3 (xyz) or N×4 (xyz + intensity), got " +
                              std::to_string(m.rows()) + "×" + std::to_string(m.cols()));
        if (m.rowStride() < 0 || m.colStride() < 0)
            throw ConfigError("points: an Eigen point matrix with a negative stride is not supported (row stride " +
                              std::to_string(m.rowStride()) + ", column stride " + std::to_string(m.colStride()) + ")");
        return PointSpan(m.data(), std::size_t(m.rows()), std::size_t(m.rowStride()), std::size_t(m.colStride()));
    } else {
        return PointSpan();
    }
}

/// The same view, named: crmap::point_span(M) where a PointSpan is wanted explicitly (auto, templates).
template <class Derived>
PointSpan point_span(const Eigen::DenseBase<Derived>& points) {
    return point_span_of(PointSpanAdapter{}, points);
}

/// A Pose from a 4×4 homogeneous matrix ([R t; 0 0 0 1]) or a 3×4 [R | t] matrix, float or double,
/// any storage order: Pose::from_matrix4's checks (finite, last row [0 0 0 1] to 1e-9, R within
/// Pose::kMaxRotationDeviation of a rotation, det R > 0) and R orthonormalised. Throws ConfigError
/// naming `name` otherwise; a dynamic-size matrix of another shape throws too.
template <class Derived>
Pose to_pose(const Eigen::MatrixBase<Derived>& T, const char* name = "T") {
    constexpr int rows = Derived::RowsAtCompileTime, cols = Derived::ColsAtCompileTime;
    static_assert(rows == Eigen::Dynamic || rows == 3 || rows == 4, "crmap::to_pose: a pose matrix is 4×4 or 3×4");
    static_assert(cols == Eigen::Dynamic || cols == 4, "crmap::to_pose: a pose matrix is 4×4 or 3×4");
    if (!((T.rows() == 4 || T.rows() == 3) && T.cols() == 4))
        throw ConfigError(std::string(name) + ": a pose matrix must be 4×4 or 3×4, got " + std::to_string(T.rows()) +
                          "×" + std::to_string(T.cols()));
    const auto M = T.eval();  // once: T may be an expression such as A * B
    double m[16] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0};
    for (Eigen::Index r = 0; r < M.rows(); ++r)
        for (Eigen::Index c = 0; c < 4; ++c) m[4 * r + c] = double(M(r, c));
    return T.rows() == 4 ? Pose::from_matrix4(m, name) : Pose::from_matrix3x4(m, name);
}

/// A Pose from an Eigen 3-D transform (Isometry3d, Affine3d, AffineCompact3d, Projective3d, or their
/// float versions), checked and orthonormalised as to_pose of its matrix. Isometry3d promises a
/// rotation but Eigen does not enforce it, so it is checked all the same.
template <class Scalar, int Mode, int Options>
Pose to_pose(const Eigen::Transform<Scalar, 3, Mode, Options>& T, const char* name = "T") {
    return to_pose(T.matrix(), name);
}

/// The pose as an Eigen::Isometry3d (p_to = T * p_from).
inline Eigen::Isometry3d to_isometry(const Pose& T) {
    Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
    out.linear() = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(T.R.data());
    out.translation() = Eigen::Vector3d(T.t.x, T.t.y, T.t.z);
    return out;
}

/// The pose as a 4×4 homogeneous matrix [R t; 0 0 0 1].
inline Eigen::Matrix4d to_matrix4(const Pose& T) { return to_isometry(T).matrix(); }

/// A Vec3 from an Eigen 3-vector (row or column, float or double), e.g. an origin_world.
template <class Derived>
Vec3 to_vec3(const Eigen::MatrixBase<Derived>& v) {
    static_assert(Derived::SizeAtCompileTime == Eigen::Dynamic || Derived::SizeAtCompileTime == 3,
                  "crmap::to_vec3: a 3-vector");
    if (v.size() != 3 || (v.rows() != 1 && v.cols() != 1))
        throw ConfigError("to_vec3: a 3-vector is wanted, got " + std::to_string(v.rows()) + "×" + std::to_string(v.cols()));
    const auto w = v.eval();
    return w.rows() == 1 ? Vec3{double(w(0, 0)), double(w(0, 1)), double(w(0, 2))}
                         : Vec3{double(w(0, 0)), double(w(1, 0)), double(w(2, 0))};
}

/// The Vec3 as an Eigen::Vector3d.
inline Eigen::Vector3d to_vector3d(const Vec3& v) { return {v.x, v.y, v.z}; }

}  // namespace crmap
