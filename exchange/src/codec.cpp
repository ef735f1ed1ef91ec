// Factor codes (codec.h).
#include "crmap/exchange/codec.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "crmap/errors.h"

namespace crmap {
namespace exchange {

void CodecOptions::validate() const {
    if (code_bits < 4 || code_bits > 12)
        throw ConfigError("codec: code_bits must be in [4, 12], got " + std::to_string(code_bits));
    const double quarters = max_abs_log_ratio * 4.0;
    if (!(quarters >= 1.0 && quarters <= 255.0 && quarters == std::floor(quarters)))
        throw ConfigError("codec: max_abs_log_ratio must be a multiple of 0.25 in [0.25, 63.75], got " +
                          std::to_string(max_abs_log_ratio));
}

FactorCodec::FactorCodec(const CodecOptions& options) : options_(options) {
    options_.validate();
    step_ = options_.max_abs_log_ratio / double((1u << (options_.code_bits - 1)) - 2);
}

std::uint32_t FactorCodec::encode(const crm_factor& f) const {
    double owed = 0.0;
    return encode(f, &owed);
}

std::uint32_t FactorCodec::encode(const crm_factor& f, double* owed) const {
    const double a = f.a, b = f.b;
    if (!(std::isfinite(a) && std::isfinite(b) && b >= 0.0 && a + b >= 0.0 && (a + b > 0.0 || b > 0.0)))
        throw ConfigError("codec: (a = " + std::to_string(a) + ", b = " + std::to_string(b) +
                          ") is not a linear factor with a + b >= 0, b >= 0");
    if (b == 0.0) return infinite_code();  // L = ∞ and L = 0 are exact: nothing owed changes
    if (a + b == 0.0) return 0;
    const double log_l = std::log((a + b) / b) + *owed;
    const double q = std::nearbyint(log_l / step_) + double(unit_code());
    const double clamped = std::clamp(q, 1.0, double(infinite_code() - 1));  // never to the exact codes
    const auto code = std::uint32_t(clamped);
    *owed = clamped == q ? log_l - log_ratio(code) : 0.0;
    return code;
}

double FactorCodec::log_ratio(std::uint32_t code) const {
    if (code >= num_codes()) throw FormatError("codec: code " + std::to_string(code) + " is beyond " + std::to_string(bits()) + " bits");
    if (code == 0) return -std::numeric_limits<double>::infinity();
    if (code == infinite_code()) return std::numeric_limits<double>::infinity();
    return (double(code) - double(unit_code())) * step_;
}

crm_factor FactorCodec::decode(std::uint32_t code) const {
    const double log_l = log_ratio(code);
    if (code == 0) return {-1.0f, 1.0f};              // 1 − m
    if (code == infinite_code()) return {1.0f, 0.0f};  // m
    // f(m) ∝ 1 + (L − 1) m, scaled so its larger end is 1 (crm_scale_factor's convention).
    if (log_l >= 0.0) {
        const double inv_l = std::exp(-log_l);
        return {float(1.0 - inv_l), float(inv_l)};
    }
    return {float(std::exp(log_l) - 1.0), 1.0f};
}

}  // namespace exchange
}  // namespace crmap
