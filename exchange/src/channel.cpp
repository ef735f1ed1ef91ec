// The in-process lossy link (channel.h).
#include "crmap/exchange/channel.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "crmap/errors.h"

namespace crmap {
namespace exchange {

void ChannelOptions::validate() const {
    auto probability = [](double p, const char* name) {
        if (!(p >= 0.0 && p <= 1.0)) throw ConfigError(std::string("channel: ") + name + " must be in [0, 1], got " + std::to_string(p));
    };
    probability(loss, "loss");
    probability(burst_enter, "burst_enter");
    probability(burst_exit, "burst_exit");
    probability(duplicate, "duplicate");
    if (burst_enter > 0.0 && burst_exit == 0.0)
        throw ConfigError("channel: burst_exit must be > 0 when burst_enter is (a burst would never end: every later copy lost)");
    if (repeats < 1 || repeats > 64) throw ConfigError("channel: repeats must be in [1, 64], got " + std::to_string(repeats));
    if (!(max_delay_s >= 0.0 && std::isfinite(max_delay_s))) throw ConfigError("channel: max_delay_s must be finite and >= 0");
    if (!(rate_bytes_per_s >= 0.0 && std::isfinite(rate_bytes_per_s)))
        throw ConfigError("channel: rate_bytes_per_s must be finite and >= 0");
}

LossyChannel::LossyChannel(const ChannelOptions& options) : options_(options), rng_(options.seed) { options_.validate(); }

namespace {
void require_finite_time(double now_s, const char* call) {
    if (!std::isfinite(now_s)) throw ConfigError(std::string("channel: ") + call + ": now_s must be finite, got " + std::to_string(now_s));
}
}  // namespace

void LossyChannel::send(const std::vector<std::uint8_t>& packet, double now_s) {
    require_finite_time(now_s, "send");
    std::uniform_real_distribution<double> u(0.0, 1.0);
    ++stats_.sent;
    if (options_.rate_bytes_per_s > 0.0) {
        if (started_) tokens_ += options_.rate_bytes_per_s * std::max(0.0, now_s - last_s_);
        tokens_ = std::min(tokens_, options_.rate_bytes_per_s);
        if (!started_) tokens_ = options_.rate_bytes_per_s;
        started_ = true;
        last_s_ = now_s;
    }
    for (int c = 0; c < options_.repeats; ++c) {
        ++stats_.copies;
        if (options_.rate_bytes_per_s > 0.0) {
            if (tokens_ < double(packet.size())) {
                ++stats_.rate_dropped;
                continue;
            }
            tokens_ -= double(packet.size());
        }
        if (options_.burst_enter > 0.0) bad_ = bad_ ? u(rng_) >= options_.burst_exit : u(rng_) < options_.burst_enter;
        if (bad_ || u(rng_) < options_.loss) {
            ++stats_.lost;
            continue;
        }
        const int deliveries = u(rng_) < options_.duplicate ? 2 : 1;
        stats_.duplicated += std::size_t(deliveries - 1);
        for (int d = 0; d < deliveries; ++d) {
            const double due = now_s + options_.max_delay_s * u(rng_);
            if ((options_.max_pending_packets != 0 && in_flight_.size() >= options_.max_pending_packets) ||
                (options_.max_pending_bytes != 0 && packet.size() > options_.max_pending_bytes - std::min(pending_bytes_, options_.max_pending_bytes))) {
                ++stats_.queue_dropped;
                continue;
            }
            in_flight_.push_back({due, next_order_++, packet});
            pending_bytes_ += packet.size();
        }
    }
}

std::vector<std::vector<std::uint8_t>> LossyChannel::receive(double now_s) {
    require_finite_time(now_s, "receive");
    std::sort(in_flight_.begin(), in_flight_.end(), [](const InFlight& a, const InFlight& b) {
        return a.due_s != b.due_s ? a.due_s < b.due_s : a.order < b.order;
    });
    std::vector<std::vector<std::uint8_t>> out;
    std::size_t n = 0;
    while (n < in_flight_.size() && in_flight_[n].due_s <= now_s) {
        pending_bytes_ -= in_flight_[n].bytes.size();
        out.push_back(std::move(in_flight_[n++].bytes));
    }
    in_flight_.erase(in_flight_.begin(), in_flight_.begin() + long(n));
    stats_.delivered += out.size();
    return out;
}

std::vector<std::vector<std::uint8_t>> LossyLink::receive(int timeout_ms) {
    if (timeout_ms > 0) now_s_ += double(timeout_ms) / 1000.0;  // the wait passes on the simulated clock
    return channel_.receive(now_s_);
}

}  // namespace exchange
}  // namespace crmap
