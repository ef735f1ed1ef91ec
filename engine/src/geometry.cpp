#include "crmap/geometry.h"

#include <cmath>
#include <sstream>

#include "crmap/errors.h"

namespace crmap {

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
    Pose p;
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) p.R[std::size_t(3 * r + c)] = m[4 * r + c];
    p.t = {m[3], m[7], m[11]};
    p.validate(name);
    return p;
}

Pose Pose::from_matrix3x4(const double* m, const char* name) {
    Pose p;
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) p.R[std::size_t(3 * r + c)] = m[4 * r + c];
    p.t = {m[3], m[7], m[11]};
    p.validate(name);
    return p;
}

void Pose::validate(const char* name) const {
    for (std::size_t i = 0; i < 9; ++i)
        if (!std::isfinite(R[i]))
            throw ConfigError(std::string(name) + ": rotation entry " + std::to_string(i) + " is not finite");
    if (!std::isfinite(t.x) || !std::isfinite(t.y) || !std::isfinite(t.z))
        throw ConfigError(std::string(name) + ": translation is not finite");
    double worst = 0.0;
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
            double dot = 0.0;
            for (int r = 0; r < 3; ++r) dot += R[std::size_t(3 * r + a)] * R[std::size_t(3 * r + b)];
            worst = std::fmax(worst, std::fabs(dot - (a == b ? 1.0 : 0.0)));
        }
    const double det = R[0] * (R[4] * R[8] - R[5] * R[7]) - R[1] * (R[3] * R[8] - R[5] * R[6]) +
                       R[2] * (R[3] * R[7] - R[4] * R[6]);
    if (worst > 1e-5 || det <= 0.0) {
        std::ostringstream msg;
        msg << name << ": rotation is not orthonormal with det +1 (max |RᵀR − I| = " << worst << ", det = " << det
            << ")";
        throw ConfigError(msg.str());
    }
}

}  // namespace crmap
