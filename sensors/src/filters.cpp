#include "crmap/sensors/filters.h"

#include <cmath>
#include <sstream>
#include <unordered_map>

#include "crmap/errors.h"

namespace crmap {
namespace sensors {

void VeilingFilterOptions::validate() const {
    auto bad = [](const char* name, double v) {
        std::ostringstream s;
        s << "VeilingFilterOptions." << name << " is out of range: " << v;
        throw ConfigError(s.str());
    };
    if (!(bin_deg > 0.0 && bin_deg <= 10.0)) bad("bin_deg", bin_deg);
    if (neighbourhood < 1 || neighbourhood > 10) bad("neighbourhood", neighbourhood);
    if (!(min_jump_m >= 0.0 && std::isfinite(min_jump_m))) bad("min_jump_m", min_jump_m);
    if (!(min_jump_fraction >= 0.0 && min_jump_fraction < 1.0)) bad("min_jump_fraction", min_jump_fraction);
    if (!(max_incidence_deg > 0.0 && max_incidence_deg < 90.0)) bad("max_incidence_deg", max_incidence_deg);
}

std::vector<bool> find_veiling_points(const PointSpan& pts, const VeilingFilterOptions& opt) {
    opt.validate();
    const double deg = 3.141592653589793 / 180.0;
    const double bin = opt.bin_deg * deg;
    const double cos_max = std::cos(opt.max_incidence_deg * deg);
    // Range image: bin (azimuth, elevation) → the points in it.
    std::unordered_map<unsigned long long, std::vector<std::size_t>> cells;
    std::vector<long long> az(pts.size()), el(pts.size());
    std::vector<double> range(pts.size(), 0.0);
    // Bins may be negative: pack them as unsigned (shifting a negative value is undefined; UBSan).
    auto key = [](long long a, long long e) {
        return (static_cast<unsigned long long>(a) << 32) ^ (static_cast<unsigned long long>(e) & 0xffffffffULL);
    };
    for (std::size_t n = 0; n < pts.size(); ++n) {
        const Vec3 p = pts[n];
        const double r = std::sqrt(p.x * p.x + p.y * p.y + p.z * p.z);
        if (!std::isfinite(r) || r <= 0.0) continue;
        range[n] = r;
        az[n] = (long long)std::floor(std::atan2(p.y, p.x) / bin);
        el[n] = (long long)std::floor(std::asin(p.z / r) / bin);
        cells[key(az[n], el[n])].push_back(n);
    }
    std::vector<bool> flagged(pts.size(), false);
    for (std::size_t n = 0; n < pts.size(); ++n) {
        if (range[n] <= 0.0) continue;
        const Vec3 p = pts[n];
        const double r = range[n];
        const double jump = std::fmax(opt.min_jump_m, opt.min_jump_fraction * r);
        bool nearer = false, farther = false;
        for (int da = -opt.neighbourhood; da <= opt.neighbourhood; ++da)
            for (int de = -opt.neighbourhood; de <= opt.neighbourhood; ++de) {
                const auto it = cells.find(key(az[n] + da, el[n] + de));
                if (it == cells.end()) continue;
                for (std::size_t m : it->second) {
                    const double dr = range[m] - r;
                    if (m == n || std::fabs(dr) < jump) continue;
                    const Vec3 q = pts[m];
                    const double sx = q.x - p.x, sy = q.y - p.y, sz = q.z - p.z;
                    const double len = std::sqrt(sx * sx + sy * sy + sz * sz);
                    // |cos| of the angle between the segment and the beam through p.
                    if (std::fabs((sx * p.x + sy * p.y + sz * p.z) / (len * r)) > cos_max) (dr < 0 ? nearer : farther) = true;
                }
            }
        // A point with surfaces both before and behind it along its own line of sight lies between
        // them: a mixed pixel. The true points of a depth edge have a jump on one side only.
        flagged[n] = nearer && farther;
    }
    return flagged;
}

std::vector<double> remove_veiling_points(const PointSpan& pts, const VeilingFilterOptions& opt, std::size_t* removed) {
    const auto flagged = find_veiling_points(pts, opt);
    std::vector<double> kept;
    kept.reserve(pts.size() * 3);
    std::size_t n_removed = 0;
    for (std::size_t n = 0; n < pts.size(); ++n) {
        if (flagged[n]) {
            ++n_removed;
            continue;
        }
        const Vec3 p = pts[n];
        kept.insert(kept.end(), {p.x, p.y, p.z});
    }
    if (removed) *removed = n_removed;
    return kept;
}

}  // namespace sensors
}  // namespace crmap
