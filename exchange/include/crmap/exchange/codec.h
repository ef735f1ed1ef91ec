// Factor codes (docs/exchange-protocol.md): how one CRM update factor travels as a few bits.
//
// A CRM update multiplies a belief by a linear factor f(m) ∝ a·m + b; up to scale it is one number, the
// likelihood ratio L = f(1)/f(0) = (a + b)/b, f(m) ∝ 1 + (L − 1)·m. A code quantises log L; decoding
// scales the factor by the kernel header's rule for K1's factors (crm_scale_factor in
// crmap/kernels/crm_math.h: divided by max(f(0), f(1)), so its larger end is 1).
#pragma once

#include <cstdint>

#include "crmap/kernels/crm_types.h"

namespace crmap {
namespace exchange {

/// How factors are quantised. Codes: 0 is L = 0 exactly (the no-return factor 1 − m), 2^bits − 1 is
/// L = ∞ exactly (the factor m), and the codes between are log L on a uniform grid of step
/// R / (2^(bits−1) − 2) from −R to R + step, with log L = 0 (L = 1, no change) exact; a finite log L
/// beyond the grid clamps to its ends, never to the exact codes.
struct CodecOptions {
    int code_bits = 8;                 ///< 4..12
    double max_abs_log_ratio = 8.0;    ///< R (nats), a multiple of 1/4 in [0.25, 63.75]

    /// Throws ConfigError naming the invalid field.
    void validate() const;
};

/// Factor ↔ code (CodecOptions).
class FactorCodec {
public:
    /// Throws ConfigError for invalid options (CodecOptions::validate).
    explicit FactorCodec(const CodecOptions& options = CodecOptions{});

    const CodecOptions& options() const { return options_; }
    int bits() const { return options_.code_bits; }
    std::uint32_t num_codes() const { return std::uint32_t(1) << options_.code_bits; }
    std::uint32_t infinite_code() const { return num_codes() - 1; }
    /// The code of L = 1.
    std::uint32_t unit_code() const { return num_codes() / 2 - 1; }
    /// log L between two neighbouring finite codes (nats).
    double step() const { return step_; }

    /// The nearest code of a factor (a + b ≥ 0, b ≥ 0, not both 0; throws ConfigError otherwise).
    std::uint32_t encode(const crm_factor& f) const;
    /// The same with error feedback: the nearest code of log L + *owed_log_ratio, and *owed_log_ratio
    /// becomes what that code leaves unsent (|·| ≤ step/2), so that a voxel's many weak factors, each
    /// nearer L = 1 than the next code, still add up to the codes their sum of log L needs. L = 0 and
    /// L = ∞ are exact and leave it as it is; a log L clamped to the grid's ends sets it to 0.
    std::uint32_t encode(const crm_factor& f, double* owed_log_ratio) const;
    /// log L of a code: −∞ for 0, +∞ for infinite_code(). Throws FormatError for code ≥ num_codes().
    double log_ratio(std::uint32_t code) const;
    /// The factor of a code, scaled so that max(f(0), f(1)) = 1 (crm_scale_factor's rule, as K1's are).
    crm_factor decode(std::uint32_t code) const;

private:
    CodecOptions options_;
    double step_ = 0.0;
};

}  // namespace exchange
}  // namespace crmap
