// Small geometric value types at the engine's edge: points come in as spans of float or double xyz,
// poses as rigid transforms. No foreign types (PCL, Eigen, OpenVDB) appear in the public API.
#pragma once

#include <array>
#include <cstddef>

namespace crmap {

/// A 3-vector in metres (or a direction), frame given by the variable's name.
struct Vec3 {
    double x = 0.0;
    double y = 0.0;
    double z = 0.0;
};

/// Rigid transform T_to_from: p_to = R · p_from + t. R is row-major.
struct Pose {
    std::array<double, 9> R{1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0};
    Vec3 t;

    /// Builds a pose from a row-major 4×4 homogeneous matrix and validates it (see validate()).
    /// `name` names the parameter in error messages.
    static Pose from_matrix4(const double* m16, const char* name = "T");

    /// Builds a pose from a row-major 3×4 [R | t] matrix (KITTI pose-file layout) and validates it.
    static Pose from_matrix3x4(const double* m12, const char* name = "T");

    /// Throws ConfigError naming `name` unless every entry is finite and R is a rotation
    /// (‖RᵀR − I‖_max ≤ 1e-5, which admits rotations printed with six significant
    /// digits as pose files do, and det R > 0).
    void validate(const char* name) const;

    /// R · p + t.
    Vec3 apply(const Vec3& p) const {
        return {R[0] * p.x + R[1] * p.y + R[2] * p.z + t.x, R[3] * p.x + R[4] * p.y + R[5] * p.z + t.y,
                R[6] * p.x + R[7] * p.y + R[8] * p.z + t.z};
    }
};

/// A read-only view of `size` points stored as rows of float or double with x, y, z in the first
/// three entries of each row and `row_stride` entries between row starts (3 for packed xyz, 4 for
/// xyz + intensity). The caller keeps the memory alive while the view is used.
class PointSpan {
public:
    PointSpan() = default;
    PointSpan(const float* data, std::size_t size, std::size_t row_stride = 3)
        : f32_(data), size_(size), stride_(row_stride) {}
    PointSpan(const double* data, std::size_t size, std::size_t row_stride = 3)
        : f64_(data), size_(size), stride_(row_stride) {}

    std::size_t size() const { return size_; }
    bool empty() const { return size_ == 0; }

    Vec3 operator[](std::size_t i) const {
        if (f64_) {
            const double* p = f64_ + i * stride_;
            return {p[0], p[1], p[2]};
        }
        const float* p = f32_ + i * stride_;
        return {p[0], p[1], p[2]};
    }

private:
    const float* f32_ = nullptr;
    const double* f64_ = nullptr;
    std::size_t size_ = 0;
    std::size_t stride_ = 3;
};

}  // namespace crmap
