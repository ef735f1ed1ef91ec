// The sender (sender.h): pending evidence per 8³-voxel block, packets filled heaviest evidence first.
#include "crmap/exchange/sender.h"

#include <sodium.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <string>
#include <utility>

#include "crmap/errors.h"
#include "crypto.h"
#include "wire.h"

namespace crmap {
namespace exchange {

using wire::from_morton;
using wire::morton;

void SenderOptions::validate() const {
    codec.validate();
    resolution_tag(voxel_size_m);
    if (tag_bytes < 4 || tag_bytes > 32) throw ConfigError("sender: tag_bytes must be in [4, 32], got " + std::to_string(tag_bytes));
    if (payload_bytes != 0) {
        // Every entry must fit a packet of its own, or poll() could not send it: the largest one-entry
        // packet has a voxel at the corner of the delta range, the largest code and the largest count.
        PacketHeader h;
        h.codec = codec;
        h.resolution_tag = resolution_tag(voxel_size_m);
        const FactorCodec c(codec);
        const DeltaEntry corner{{-kMaxDeltaIndex, -kMaxDeltaIndex, -kMaxDeltaIndex}, c.num_codes() - 1, kMaxEntryCount};
        const std::size_t largest = encode_packet(h, {corner}, TeamKey{}, tag_bytes).size();
        if (payload_bytes < largest)
            throw ConfigError("sender: payload_bytes must be 0 (unbounded) or at least " + std::to_string(largest) +
                              " (one entry in a packet, with " + std::to_string(tag_bytes) + " tag bytes), got " +
                              std::to_string(payload_bytes));
    }
    if (!(budget_bytes_per_s >= 0.0 && std::isfinite(budget_bytes_per_s)))
        throw ConfigError("sender: budget_bytes_per_s must be finite and >= 0");
    if (!(ageing_s > 0.0 && std::isfinite(ageing_s))) throw ConfigError("sender: ageing_s must be finite and > 0");
    if (session_packets < 1 || session_packets > (std::uint32_t(1) << 31))
        throw ConfigError("sender: session_packets must be in [1, 2^31], got " + std::to_string(session_packets));
}

namespace {
// A random non-zero session (0 means "draw one" in SenderOptions).
std::uint32_t random_session() {
    crypto::ensure_sodium();
    std::uint32_t s = 0;
    while (s == 0) s = randombytes_random();
    return s;
}
}  // namespace

DeltaSender::DeltaSender(const SenderOptions& options, const TeamKey& key)
    : options_(options), key_(key), codec_((options.validate(), options.codec)), resolution_(resolution_tag(options.voxel_size_m)),
      session_(options.session != 0 ? options.session : random_session()), next_sequence_(options.first_sequence) {}

namespace {
SenderOptions with_voxel_size(SenderOptions o, double voxel_size_m) {
    o.voxel_size_m = voxel_size_m;
    return o;
}
}  // namespace

DeltaSender::DeltaSender(const Map& map, SenderOptions options, const TeamKey& key)
    : DeltaSender(with_voxel_size(std::move(options), map.voxel_size_m()), key) {}

PacketHeader DeltaSender::next_header() const {
    PacketHeader h;
    h.origin = options_.origin;
    h.session = session_;
    h.sequence = next_sequence_;
    h.resolution_tag = resolution_;
    h.codec = options_.codec;
    return h;
}

void DeltaSender::packet_sent() {
    ++next_sequence_;  // wraps from 2^32 − 1 to 0: receivers compare sequences in serial-number arithmetic
    if (++session_sent_ >= options_.session_packets) {
        // A new session before the sequences of this one span 2^31 (SenderOptions::session_packets).
        std::uint32_t next = random_session();
        while (next == session_) next = random_session();
        session_ = next;
        session_sent_ = 0;
    }
}

namespace {
void require_finite_time(double now_s, const char* call) {
    if (!std::isfinite(now_s)) throw ConfigError(std::string("sender: ") + call + ": now_s must be finite, got " + std::to_string(now_s));
}
}  // namespace

void DeltaSender::add(const AppliedFactor* factors, std::size_t count, double now_s) {
    require_finite_time(now_s, "add");
    // Every factor is checked first (the codec throws for one that is not linear), so a bad factor
    // changes nothing. A voxel beyond the delta range is not bad input but a map larger than packets can
    // address: its evidence stays local and is counted. Each voxel's rounding is fed forward into its
    // next factor (FactorCodec's error feedback), across add() calls and polls: the many weak factors
    // one frame gives a voxel (a factor sink hands them over batch by batch, one ray at a time on the
    // sequential backend), and the weak factors of many frames, are not all rounded to L = 1 and lost.
    for (std::size_t n = 0; n < count; ++n) (void)codec_.encode(factors[n].factor);
    std::vector<std::uint32_t> codes(count);
    std::size_t out_of_range = 0;
    for (std::size_t n = 0; n < count; ++n) {
        if (!wire::in_delta_range(factors[n].voxel)) {
            codes[n] = codec_.unit_code();
            ++out_of_range;
            continue;
        }
        Owed& owed = owed_[morton(factors[n].voxel)];
        codes[n] = codec_.encode(factors[n].factor, &owed.log_ratio);
        owed.poll = polls_;
    }
    stats_.factors_out_of_range += out_of_range;
    for (std::size_t n = 0; n < count; ++n) {
        if (codes[n] == codec_.unit_code()) continue;  // L = 1 changes nothing (or out of range, above)
        const std::uint64_t key = morton(factors[n].voxel);
        auto [bit, fresh_block] = blocks_.try_emplace(key >> kBlockShift);
        Block& b = bit->second;
        if (fresh_block) b.since_s = now_s;
        auto& histogram = b.voxels[key];
        auto h = std::find_if(histogram.begin(), histogram.end(), [&](const auto& e) { return e.first == codes[n]; });
        if (h == histogram.end() || h->second == kMaxEntryCount) {
            histogram.push_back({codes[n], 1});  // a full bin starts another (sent as its own entry)
            ++b.bins;
        } else {
            ++h->second;
        }
        b.weight += weight_of(codes[n]);
        ++b.factors;
        ++pending_count_;
    }
    stats_.factors_added += count;
}

double DeltaSender::weight_of(std::uint32_t code) const {
    return std::min(std::fabs(codec_.log_ratio(code)), options_.codec.max_abs_log_ratio);
}

std::size_t DeltaSender::scan_packet_bytes(const PlanarScan& scan) const {
    return encode_scan_packet(next_header(), scan, key_, options_.tag_bytes).size();
}

void DeltaSender::add_scan(const PlanarScan& scan) {
    const std::size_t bytes = scan_packet_bytes(scan);
    if (options_.payload_bytes != 0 && bytes > options_.payload_bytes)
        throw ConfigError("sender: a scan packet of " + std::to_string(bytes) + " bytes does not fit payload_bytes " +
                          std::to_string(options_.payload_bytes));
    scans_.push_back(scan);
}

std::size_t DeltaSender::voxel_packet_bytes(const AppliedFactor* factors, std::size_t count) const {
    SenderOptions o = options_;
    o.session = session_;  // sizes do not depend on it; no random draw
    DeltaSender probe(o, key_);
    probe.options_.budget_bytes_per_s = 0.0;
    probe.options_.session_packets = std::uint32_t(1) << 31;
    probe.add(factors, count, 0.0);
    probe.poll(0.0);
    return probe.stats_.bytes_sent;
}

std::vector<std::uint8_t> DeltaSender::make_packet(const std::vector<DeltaEntry>& entries) {
    return encode_packet(next_header(), entries, key_, options_.tag_bytes);
}

void DeltaSender::trim_owed() {
    if (options_.max_owed_voxels == 0) {
        owed_.clear();
        return;
    }
    if (owed_.size() <= options_.max_owed_voxels) return;  // nothing to do below the bound (no scan per poll)
    for (auto it = owed_.begin(); it != owed_.end();) it = it->second.log_ratio == 0.0 ? owed_.erase(it) : std::next(it);
    if (owed_.size() <= options_.max_owed_voxels) return;
    // Keep three quarters of the bound (so trimming is not every poll): the voxels added to most recently,
    // then those owed the most (the nearest to their next code), the key breaking ties.
    struct Rank {
        std::uint32_t age;
        double owed;
        std::uint64_t key;
        bool operator<(const Rank& o) const {
            if (age != o.age) return age < o.age;
            return owed != o.owed ? owed > o.owed : key < o.key;
        }
    };
    std::vector<Rank> ranks;
    ranks.reserve(owed_.size());
    for (const auto& [key, o] : owed_) ranks.push_back({polls_ - o.poll, std::fabs(o.log_ratio), key});
    const std::size_t keep = options_.max_owed_voxels - options_.max_owed_voxels / 4;
    std::nth_element(ranks.begin(), ranks.begin() + std::ptrdiff_t(keep), ranks.end());
    for (std::size_t i = keep; i < ranks.size(); ++i) owed_.erase(ranks[i].key);
}

std::vector<std::vector<std::uint8_t>> DeltaSender::poll(double now_s) {
    require_finite_time(now_s, "poll");
    trim_owed();  // what the codes owe is carried to the next frames, within max_owed_voxels
    ++polls_;
    std::vector<std::vector<std::uint8_t>> packets;
    const bool limited = options_.budget_bytes_per_s > 0.0;
    if (limited) {
        // One second deep, and never too shallow for one packet; full at the first poll, so it sends as a
        // later one would.
        const double depth = std::max(options_.budget_bytes_per_s, double(options_.payload_bytes));
        tokens_ = polled_ ? std::min(depth, tokens_ + options_.budget_bytes_per_s * std::max(0.0, now_s - last_poll_s_)) : depth;
        polled_ = true;
        last_poll_s_ = now_s;
    }
    // Queued scans first, oldest first: each one packet.
    std::size_t scans_done = 0;
    for (; scans_done < scans_.size(); ++scans_done) {
        auto packet = encode_scan_packet(next_header(), scans_[scans_done], key_, options_.tag_bytes);
        if (limited && double(packet.size()) > tokens_) break;
        if (limited) tokens_ -= double(packet.size());
        packet_sent();
        ++stats_.packets_sent;
        ++stats_.scans_sent;
        stats_.bytes_sent += packet.size();
        packets.push_back(std::move(packet));
    }
    scans_.erase(scans_.begin(), scans_.begin() + long(scans_done));
    if (!scans_.empty() || blocks_.empty()) return packets;
    // Most (aged) evidence per entry first, block by block (a block's voxels in Morton order, so a
    // packet's keys are close together); with a budget, only as many blocks as its packets could hold.
    std::vector<std::pair<double, std::uint64_t>> order;
    order.reserve(blocks_.size());
    for (const auto& kv : blocks_) {
        const Block& b = kv.second;
        const double age = 1.0 + std::max(0.0, now_s - b.since_s) / options_.ageing_s;
        order.push_back({-b.weight / double(b.bins) * age, kv.first});
    }
    std::sort(order.begin(), order.end());
    // An entry takes at least 2 bits (a key delta and a rank of one bit each).
    const std::size_t entry_cap =
        limited ? std::size_t(std::max(tokens_, 0.0) * 4.0) + 1 : std::numeric_limits<std::size_t>::max();
    // A voxel's bins alternate between those that lower its high levels (L < 1) and those that raise
    // them, strongest first, in proportion to their counts: a voxel whose bins span packets (or polls,
    // under a budget) then sends a balanced share in each, not its passes in one and its returns later
    // (the receiver interleaves what one apply() takes; the map's mass floor makes the order matter).
    std::vector<DeltaEntry> queue;
    std::vector<std::pair<std::uint32_t, std::uint32_t>> lower, raise;
    for (const auto& o : order) {
        if (queue.size() >= entry_cap) break;
        for (const auto& kv : blocks_[o.second].voxels) {
            lower.clear();
            raise.clear();
            for (const auto& hc : kv.second) (hc.first < codec_.unit_code() ? lower : raise).push_back(hc);
            std::sort(lower.begin(), lower.end());
            std::sort(raise.begin(), raise.end(), std::greater<>());
            std::uint64_t lowered = 0, raised = 0, lower_total = 0, raise_total = 0;
            for (const auto& hc : lower) lower_total += hc.second;
            for (const auto& hc : raise) raise_total += hc.second;
            const VoxelIndex voxel = from_morton(kv.first);
            for (std::size_t i = 0, j = 0; i < lower.size() || j < raise.size();) {
                // The group whose share so far lags its total more goes next.
                const bool take_lower = j == raise.size() ||
                                        (i < lower.size() && double(lowered) * double(raise_total) <= double(raised) * double(lower_total));
                const auto& hc = take_lower ? lower[i++] : raise[j++];
                (take_lower ? lowered : raised) += hc.second;
                queue.push_back({voxel, hc.first, hc.second});
            }
        }
    }

    std::size_t done = 0;
    while (done < queue.size()) {
        // The longest run of the queue that fits the payload: grow by doubling, then bisect.
        // At most kMaxPacketFactors factors per packet (counts add up in aggregated evidence).
        std::size_t fit = 0;
        for (std::uint64_t factors_in = 0; done + fit < queue.size(); ++fit) {
            factors_in += queue[done + fit].count;
            if (factors_in > kMaxPacketFactors) break;
        }
        std::vector<std::uint8_t> packet;
        if (options_.payload_bytes != 0) {
            auto size_of = [&](std::size_t n) {
                return make_packet(std::vector<DeltaEntry>(queue.begin() + long(done), queue.begin() + long(done + n))).size();
            };
            std::size_t lo = 1, hi = 1;  // one entry always fits (SenderOptions::validate)
            while (hi < fit && size_of(std::min(fit, 2 * hi)) <= options_.payload_bytes) hi = std::min(fit, 2 * hi);
            lo = hi;
            hi = std::min(fit, 2 * hi);
            while (lo < hi) {  // largest n in [lo, hi] that fits
                const std::size_t mid = (lo + hi + 1) / 2;
                if (size_of(mid) <= options_.payload_bytes)
                    lo = mid;
                else
                    hi = mid - 1;
            }
            fit = lo;
        }
        packet = make_packet(std::vector<DeltaEntry>(queue.begin() + long(done), queue.begin() + long(done + fit)));
        if (limited && double(packet.size()) > tokens_) break;
        if (limited) tokens_ -= double(packet.size());
        std::size_t factors = 0;
        for (std::size_t n = done; n < done + fit; ++n) {
            // Remove the sent bin from its voxel's histogram.
            const std::uint64_t key = morton(queue[n].voxel);
            Block& b = blocks_[key >> kBlockShift];
            auto& histogram = b.voxels[key];
            auto h = std::find_if(histogram.begin(), histogram.end(),
                                  [&](const auto& e) { return e.first == queue[n].code && e.second == queue[n].count; });
            histogram.erase(h);
            --b.bins;
            if (histogram.empty()) b.voxels.erase(key);
            b.weight -= double(queue[n].count) * weight_of(queue[n].code);
            b.factors -= queue[n].count;
            if (b.factors == 0) blocks_.erase(key >> kBlockShift);
            pending_count_ -= queue[n].count;
            factors += queue[n].count;
        }
        done += fit;
        packet_sent();
        ++stats_.packets_sent;
        stats_.bytes_sent += packet.size();
        stats_.factors_sent += factors;
        packets.push_back(std::move(packet));
    }
    return packets;
}

}  // namespace exchange
}  // namespace crmap
