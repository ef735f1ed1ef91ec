#include "crmap/geometry.h"

#include <Eigen/Core>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>
#include <sstream>

#include "crmap/errors.h"

namespace crmap {

namespace {

using RowMajor3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;

void check_finite(const Pose& p, const char* name) {
    for (std::size_t i = 0; i < 9; ++i)
        if (!std::isfinite(p.R[i]))
            throw ConfigError(std::string(name) + ": rotation entry " + std::to_string(i) + " is not finite");
    if (!std::isfinite(p.t.x) || !std::isfinite(p.t.y) || !std::isfinite(p.t.z))
        throw ConfigError(std::string(name) + ": translation is not finite");
}

// Throws unless max |RᵀR − I| ≤ tolerance and det R > 0, naming the parameter and the measured values.
void check_rotation(const Pose& p, const char* name, double tolerance) {
    const double worst = p.rotation_deviation();
    const double det = Eigen::Map<const RowMajor3>(p.R.data()).determinant();
    if (worst > tolerance || det <= 0.0) {
        std::ostringstream msg;
        msg << name << ": rotation is not orthonormal with det +1 (max |RᵀR − I| = " << worst << ", det = " << det
            << ")";
        if (det > 0.0 && worst <= Pose::kMaxRotationDeviation)
            msg << "; Pose::orthonormalized, from_matrix4 and to_pose accept up to " << Pose::kMaxRotationDeviation
                << " and return the nearest rotation";
        else
            msg << "; at most " << tolerance << " is accepted";
        throw ConfigError(msg.str());
    }
}

}  // namespace

Pose Pose::from_matrix4(const double* m, const char* name) {
    for (int i = 0; i < 16; ++i)
        if (!std::isfinite(m[i]))
            throw ConfigError(std::string(name) + ": entry " + std::to_string(i) + " is not finite");
    const double tol = 1e-9;
    if (std::fabs(m[12]) > tol || std::fabs(m[13]) > tol || std::fabs(m[14]) > tol || std::fabs(m[15] - 1.0) > tol) {
        std::ostringstream msg;
        msg << name << ": the last row of a 4x4 pose must be [0 0 0 1], got [" << m[12] << ' ' << m[13] << ' '
            << m[14] << ' ' << m[15] << ']';
        throw ConfigError(msg.str());
    }
    return from_matrix3x4(m, name);
}

Pose Pose::from_matrix3x4(const double* m, const char* name) {
    Pose p;
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) p.R[std::size_t(3 * r + c)] = m[4 * r + c];
    p.t = {m[3], m[7], m[11]};
    return p.orthonormalized(name);
}

double Pose::rotation_deviation() const {
    const Eigen::Map<const RowMajor3> M(R.data());
    return (M.transpose() * M - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
}

Pose Pose::orthonormalized(const char* name) const {
    check_finite(*this, name);
    check_rotation(*this, name, kMaxRotationDeviation);
    // Exact rotations (the identity, cos/sin matrices, quaternion products) keep their bits.
    if (rotation_deviation() <= 1e-12) return *this;
    // The nearest rotation to M in the Frobenius norm is the polar factor U Vᵀ of M = U Σ Vᵀ; det M > 0
    // (checked) makes det U Vᵀ = +1, so no reflection needs undoing.
    const Eigen::JacobiSVD<Eigen::Matrix3d> svd(Eigen::Map<const RowMajor3>(R.data()),
                                                Eigen::ComputeFullU | Eigen::ComputeFullV);
    Pose out = *this;
    Eigen::Map<RowMajor3>(out.R.data()) = svd.matrixU() * svd.matrixV().transpose();
    return out;
}

Pose Pose::compose(const Pose& T_b_c) const {
    Pose T_a_c;
    for (std::size_t r = 0; r < 3; ++r)
        for (std::size_t c = 0; c < 3; ++c) {
            double s = 0.0;
            for (std::size_t k = 0; k < 3; ++k) s += R[3 * r + k] * T_b_c.R[3 * k + c];
            T_a_c.R[3 * r + c] = s;
        }
    T_a_c.t = apply(T_b_c.t);
    return T_a_c;
}

void Pose::validate(const char* name) const {
    check_finite(*this, name);
    check_rotation(*this, name, kMaxUnnormalizedDeviation);
}

}  // namespace crmap
