// The prior belief of a voxel (crm.md §1) and the planner-state probability (crm.md §5).
#include <math.h>

#include <cmath>
#include <limits>
#include <vector>

#include "crmap/errors.h"
#include "crmap/kernels/crm_math.h"
#include "map_impl.h"

namespace crmap {
namespace detail {
namespace {

// Continued fraction of the regularised incomplete beta function, evaluated with the modified Lentz
// method; converges quickly for x < (a + 1)/(a + b + 2).
double incomplete_beta_fraction(double a, double b, double x) {
    const double tiny = 1e-300;
    double c = 1.0;
    double d = 1.0 - (a + b) * x / (a + 1.0);
    if (std::fabs(d) < tiny) d = tiny;
    d = 1.0 / d;
    double h = d;
    for (int m = 1; m <= 500; ++m) {
        const double even = m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m));
        d = 1.0 + even * d;
        if (std::fabs(d) < tiny) d = tiny;
        c = 1.0 + even / c;
        if (std::fabs(c) < tiny) c = tiny;
        d = 1.0 / d;
        h *= d * c;
        const double odd = -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0));
        d = 1.0 + odd * d;
        if (std::fabs(d) < tiny) d = tiny;
        c = 1.0 + odd / c;
        if (std::fabs(c) < tiny) c = tiny;
        d = 1.0 / d;
        const double delta = d * c;
        h *= delta;
        if (std::fabs(delta - 1.0) < 1e-15) break;
    }
    return h;
}

// ln Γ(x) for x > 0. std::lgamma also writes the process-wide `signgam`, a data race when maps are made
// on several threads at once; POSIX's lgamma_r returns the sign instead.
double log_gamma(double x) {
    int sign = 0;
    return ::lgamma_r(x, &sign);
}

// I_x(a, b), the Beta(a, b) cumulative distribution at x.
double regularized_incomplete_beta(double a, double b, double x) {
    if (x <= 0.0) return 0.0;
    if (x >= 1.0) return 1.0;
    const double log_front = log_gamma(a + b) - log_gamma(a) - log_gamma(b) + a * std::log(x) + b * std::log1p(-x);
    const double front = std::exp(log_front);
    if (x < (a + 1.0) / (a + b + 2.0)) return front * incomplete_beta_fraction(a, b, x) / a;
    return 1.0 - front * incomplete_beta_fraction(b, a, 1.0 - x) / b;
}

}  // namespace

// Level j takes the Beta mass of the j-th of N equal bins of [0, 1]: Beta(1, 1) gives exactly 1/N
// per level (the uniform prior, σ = 0.2945 for N = 50), and any Beta stays a proper distribution
// even where its density is infinite at 0 or 1. The discretised mean is close to, not exactly, μ.
std::vector<float> make_prior(int levels, double prior_mean, double prior_strength) {
    const double alpha = prior_mean * prior_strength;
    const double beta = (1.0 - prior_mean) * prior_strength;
    std::vector<double> mass(static_cast<std::size_t>(levels));
    if (alpha == 1.0 && beta == 1.0) {
        for (double& m : mass) m = 1.0 / levels;
    } else {
        double previous = 0.0;
        for (int j = 0; j < levels; ++j) {
            const double upper = regularized_incomplete_beta(alpha, beta, double(j + 1) / levels);
            mass[std::size_t(j)] = upper - previous;
            previous = upper;
        }
    }
    double total = 0.0;
    for (double& m : mass) {
        if (!(m > double(CRM_MASS_FLOOR))) m = double(CRM_MASS_FLOOR);
        total += m;
    }
    std::vector<float> prior(mass.size());
    for (std::size_t j = 0; j < mass.size(); ++j) prior[j] = float(mass[j] / total);
    return prior;
}

double probability_above(const float* belief, int levels, double level) {
    double p = 0.0;
    for (int j = 0; j < levels; ++j) {
        // j / (N − 1) against the level, without the rounding of the division: j vs level·(N − 1).
        const double at = level * double(levels - 1);
        if (double(j) > at)
            p += belief[j];
        else if (double(j) == at)
            p += 0.5 * belief[j];
    }
    return p;
}

}  // namespace detail
}  // namespace crmap
