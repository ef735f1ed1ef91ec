// Small geometric value types at the engine's edge: points come in as spans of float or double xyz,
// poses as rigid transforms. This header names no foreign type; crmap/eigen.h adapts Eigen's
// (Eigen::Isometry3d, Eigen::Matrix4d, N×3 and N×4 point matrices) to these, and a PointSpan converts
// implicitly from any matrix type such an adapter header declares (see PointSpanAdapter). OpenVDB
// stays internal.
#pragma once

#include <array>
#include <cstddef>
#include <utility>

namespace crmap {

/// A 3-vector in metres (or a direction), frame given by the variable's name.
struct Vec3 {
    double x = 0.0;
    double y = 0.0;
    double z = 0.0;
};

/// Rigid transform T_to_from: p_to = R · p_from + t. R is row-major.
///
/// Poses as users have them are rotations only approximately: a 4×4 from float32 sources, or a
/// quaternion printed to 4 decimals, is orthonormal to ~1e-4. Every way of building a pose
/// (from_matrix4, from_matrix3x4, orthonormalized, crmap/eigen.h's to_pose, the readers), and every
/// sensor frontend that takes a pose (integrate_scan, integrate_depth_image, ...), accepts
/// max |RᵀR − I| ≤ kMaxRotationDeviation with det R > 0 and uses the nearest rotation.
/// validate() checks a pose that is used as it is to the tighter kMaxUnnormalizedDeviation.
struct Pose {
    std::array<double, 9> R{1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0};
    Vec3 t;

    /// The largest max |RᵀR − I| a pose may be built from (it is then orthonormalised): admits
    /// float32 matrices and quaternions rounded to 4 decimals (~1e-4), rejects a matrix that is not
    /// meant to be a rotation (a scale or shear of 0.1 %).
    static constexpr double kMaxRotationDeviation = 1e-3;
    /// The largest max |RᵀR − I| validate() admits in a pose used without orthonormalising: rotations
    /// printed with six significant digits, as pose files have them.
    static constexpr double kMaxUnnormalizedDeviation = 1e-5;

    /// Builds a pose from a row-major 4×4 homogeneous matrix: the last row must be [0 0 0 1] (to
    /// 1e-9) and R within kMaxRotationDeviation of a rotation; R becomes the nearest rotation (see
    /// orthonormalized()). Throws ConfigError naming `name` otherwise.
    static Pose from_matrix4(const double* m16, const char* name = "T");

    /// Builds a pose from a row-major 3×4 [R | t] matrix (KITTI pose-file layout), as from_matrix4 does.
    static Pose from_matrix3x4(const double* m12, const char* name = "T");

    /// This pose with R replaced by the nearest rotation in the Frobenius norm, its polar factor
    /// U Vᵀ from the singular value decomposition R = U Σ Vᵀ (Eigen's JacobiSVD); a rotation already
    /// orthonormal to 1e-12 is returned bit for bit. Throws ConfigError naming `name` and the measured
    /// deviation unless every entry is finite, max |RᵀR − I| ≤ kMaxRotationDeviation and det R > 0.
    Pose orthonormalized(const char* name) const;

    /// Throws ConfigError naming `name` unless every entry is finite and R is a rotation as it
    /// stands (max |RᵀR − I| ≤ kMaxUnnormalizedDeviation, det R > 0). The message gives the measured
    /// deviation; a rotation within kMaxRotationDeviation passes after orthonormalized().
    void validate(const char* name) const;

    /// max |RᵀR − I| over the nine entries.
    double rotation_deviation() const;

    /// This pose T_a_b followed by T_b_c: T_a_c = T_a_b · T_b_c, i.e. R = R_ab · R_bc and
    /// t = R_ab · t_bc + t_ab, so that compose(T_b_c).apply(p) = apply(T_b_c.apply(p)) up to rounding.
    /// Neither pose is checked or orthonormalised (the product of two rotations is one to rounding).
    /// Composing with the identity Pose{} on either side returns the other pose's values exactly
    /// (a −0 entry may come back as +0).
    Pose compose(const Pose& T_b_c) const;

    /// R · p + t.
    Vec3 apply(const Vec3& p) const {
        return {R[0] * p.x + R[1] * p.y + R[2] * p.z + t.x, R[3] * p.x + R[4] * p.y + R[5] * p.z + t.y,
                R[6] * p.x + R[7] * p.y + R[8] * p.z + t.z};
    }
};

/// The tag of the point-matrix adapter hook. An adapter header declares, in namespace crmap,
/// `PointSpan point_span_of(PointSpanAdapter, const M& points)` for its matrix types M; PointSpan then
/// converts implicitly from an M (crmap/eigen.h does so for Eigen's dense matrices).
struct PointSpanAdapter {};

/// A read-only view of `size` points stored as float or double, coordinate c (x, y, z for c = 0, 1, 2)
/// of point i at data[i · row_stride + c · col_stride]: rows of packed xyz (row_stride 3, col_stride
/// 1), rows of xyz + intensity (row_stride 4), or the three columns of a column-major N×3 matrix
/// (row_stride 1, col_stride N). Strides count elements. The caller keeps the memory alive while the
/// view is used; a view converted from a temporary matrix is valid only within the full expression.
class PointSpan {
public:
    PointSpan() = default;
    PointSpan(const float* data, std::size_t size, std::size_t row_stride = 3)
        : f32_(data), size_(size), stride_(row_stride) {}
    PointSpan(const double* data, std::size_t size, std::size_t row_stride = 3)
        : f64_(data), size_(size), stride_(row_stride) {}
    PointSpan(const float* data, std::size_t size, std::size_t row_stride, std::size_t col_stride)
        : f32_(data), size_(size), stride_(row_stride), col_stride_(col_stride) {}
    PointSpan(const double* data, std::size_t size, std::size_t row_stride, std::size_t col_stride)
        : f64_(data), size_(size), stride_(row_stride), col_stride_(col_stride) {}

    /// Views a matrix type for which an adapter header declares point_span_of (see PointSpanAdapter),
    /// without a copy: Eigen's N×3 and N×4 float or double matrices, maps, refs and blocks in any
    /// layout after #include <crmap/eigen.h>. Implicit, so that every function taking a PointSpan
    /// takes such a matrix.
    template <class Matrix, class = decltype(point_span_of(PointSpanAdapter{}, std::declval<const Matrix&>()))>
    PointSpan(const Matrix& points)
        : PointSpan(point_span_of(PointSpanAdapter{}, points)) {}

    std::size_t size() const { return size_; }
    bool empty() const { return size_ == 0; }

    Vec3 operator[](std::size_t i) const {
        if (f64_) {
            const double* p = f64_ + i * stride_;
            return {p[0], p[col_stride_], p[2 * col_stride_]};
        }
        const float* p = f32_ + i * stride_;
        return {p[0], p[col_stride_], p[2 * col_stride_]};
    }

private:
    const float* f32_ = nullptr;
    const double* f64_ = nullptr;
    std::size_t size_ = 0;
    std::size_t stride_ = 3;
    std::size_t col_stride_ = 1;
};

}  // namespace crmap
