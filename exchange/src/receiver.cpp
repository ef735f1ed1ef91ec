// The receiver (receiver.h): authentication, replay windows per origin and session, staging under
// the caps, and apply() in (origin, session, sequence) order.
#include "crmap/exchange/receiver.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "crmap/errors.h"

namespace crmap {
namespace exchange {

void ReceiverOptions::validate() const {
    if (team.empty()) throw ConfigError("receiver: team is empty: list the origins whose packets it accepts");
    if (tag_bytes < 4 || tag_bytes > 32) throw ConfigError("receiver: tag_bytes must be in [4, 32], got " + std::to_string(tag_bytes));
    if (window < 64 || window > kMaxWindow || (window & (window - 1)) != 0)
        throw ConfigError("receiver: window must be a power of two in [64, 2^20], got " + std::to_string(window));
    if (max_staged_factors == 0) throw ConfigError("receiver: max_staged_factors must be > 0");
    if (max_staged_packets == 0) throw ConfigError("receiver: max_staged_packets must be > 0");
    if (apply_chunk_factors == 0) throw ConfigError("receiver: apply_chunk_factors must be > 0");
    if (retired_sessions < 1 || retired_sessions > 65535)
        throw ConfigError("receiver: retired_sessions must be in [1, 65535], got " + std::to_string(retired_sessions));
}

DeltaReceiver::DeltaReceiver(Integrator& integrator, const ReceiverOptions& options, const TeamKey& key)
    : integrator_(integrator), options_(options), key_(key), resolution_(resolution_tag(integrator.map().voxel_size_m())) {
    options_.validate();
}

// Serial-number arithmetic (RFC 1982) on 32-bit sequences: d = seq − highest mod 2^32 is "ahead" for
// 0 < d < 2^31; anything else is behind by highest − seq mod 2^32 (d = 2^31, undefined in RFC 1982, is
// taken as behind: never ahead, so never a reason to move the window). The window is a power of two,
// so sequence mod window is continuous across the wrap from 2^32 − 1 to 0.
namespace {
bool is_ahead(std::uint32_t seq, std::uint32_t highest) {
    const std::uint32_t ahead = seq - highest;
    return ahead != 0 && ahead < (std::uint32_t(1) << 31);
}
}  // namespace

DeltaReceiver::Seen DeltaReceiver::classify(const Window& w, std::uint32_t session, std::uint32_t seq) const {
    if (!w.any) return Seen::NewSession;
    if (session != w.session) {
        const auto r = std::find_if(w.retired.begin(), w.retired.end(), [&](const Retired& x) { return x.session == session; });
        if (r == w.retired.end()) return Seen::NewSession;
        // Every packet seen of a superseded session lies at or behind its highest: one beyond it is new.
        return r->resumable && is_ahead(seq, r->highest) ? Seen::Resumed : Seen::Stale;
    }
    if (is_ahead(seq, w.highest)) return Seen::Fresh;
    const std::uint32_t behind = w.highest - seq;
    if (behind >= options_.window) return Seen::Stale;
    const std::uint32_t b = seq & (options_.window - 1);
    return (w.seen[b / 64] >> (b % 64)) & 1u ? Seen::Duplicate : Seen::Fresh;
}

void DeltaReceiver::mark(Window& w, Seen how, std::uint32_t session, std::uint32_t seq) const {
    const std::uint32_t n = options_.window;
    auto set = [&](std::uint32_t s) { w.seen[(s & (n - 1)) / 64] |= std::uint64_t(1) << ((s & (n - 1)) % 64); };
    auto clear = [&](std::uint32_t s) { w.seen[(s & (n - 1)) / 64] &= ~(std::uint64_t(1) << ((s & (n - 1)) % 64)); };
    if (how == Seen::NewSession || how == Seen::Resumed) {
        // Another session of this origin (it restarted, or a superseded one goes on): the current one is
        // retired with its highest sequence, its late packets up to it Stale.
        bool resumed = false;
        std::uint32_t resumed_highest = 0;
        if (how == Seen::Resumed) {
            const auto r = std::find_if(w.retired.begin(), w.retired.end(), [&](const Retired& x) { return x.session == session; });
            resumed = true;
            resumed_highest = r->highest;
            w.retired.erase(r);
        }
        if (w.any) {
            w.retired.push_back({w.session, w.highest, true});
            if (w.retired.size() > options_.retired_sessions)
                w.retired.erase(w.retired.begin(), w.retired.begin() + long(w.retired.size() - options_.retired_sessions));
        }
        w.any = true;
        w.session = session;
        w.highest = seq;
        w.seen.assign(n / 64, 0);
        set(seq);
        // A resumed session's sequences at or behind its old highest may have been seen: within the new
        // window they read as seen (Duplicate), beyond it they are Stale.
        if (resumed)
            for (std::uint32_t s = resumed_highest; seq - s < n; --s) set(s);
        return;
    }
    if (is_ahead(seq, w.highest)) {
        const std::uint32_t ahead = seq - w.highest;
        // Forget the sequences that leave the window.
        if (ahead >= n)
            std::fill(w.seen.begin(), w.seen.end(), 0);
        else
            for (std::uint32_t s = w.highest + 1; s != seq; ++s) clear(s);
        w.highest = seq;
    }
    set(seq);
}

std::size_t DeltaReceiver::staged_factors(std::uint16_t origin) const {
    const auto it = windows_.find(origin);
    return it == windows_.end() ? 0 : it->second.staged;
}

PacketStatus DeltaReceiver::receive(const std::uint8_t* data, std::size_t size) {
    ++stats_.packets;
    DecodedPacket p;
    PlanarScan scan;
    const bool is_scan = is_scan_packet(data, size);
    PacketStatus s = is_scan ? decode_scan_packet(data, size, key_, options_.tag_bytes, p.header, scan)
                             : decode_packet(data, size, key_, options_.tag_bytes, p);
    if (s == PacketStatus::Applied) {
        const std::uint16_t origin = p.header.origin;
        if (origin == options_.own_origin)
            s = PacketStatus::OwnOrigin;
        else if (std::find(options_.team.begin(), options_.team.end(), origin) == options_.team.end())
            s = PacketStatus::UnknownOrigin;
        else if (!is_scan && p.header.resolution_tag != resolution_)
            s = PacketStatus::WrongResolution;  // voxel factors hold at one voxel size; a scan is in metres
        else if (is_scan && !scan_handler_)
            s = PacketStatus::Unsupported;  // a teammate's scan this receiver cannot ray-cast
        else {
            Window& w = windows_[origin];  // team members only: bounded by the team
            const Seen seen = classify(w, p.header.session, p.header.sequence);
            // What the packet expands into: factors (the decoder bounds each packet at kMaxPacketFactors),
            // or beams for a scan.
            std::size_t units = 0;
            if (is_scan)
                units = scan.ranges_m.size();
            else
                for (const DeltaEntry& e : p.entries) units += e.count;
            if (seen == Seen::Duplicate)
                s = PacketStatus::Duplicate;
            else if (seen == Seen::Stale)
                s = PacketStatus::Stale;
            else if (units > options_.max_staged_factors - std::min(w.staged, options_.max_staged_factors) ||
                     w.staged_packets >= options_.max_staged_packets)
                s = PacketStatus::Overloaded;  // not marked as seen: a later copy may still be applied
            else {
                if (seen == Seen::NewSession) ++stats_.sessions_started;
                if (seen == Seen::Resumed) ++stats_.sessions_resumed;
                mark(w, seen, p.header.session, p.header.sequence);
                w.staged += units;
                ++w.staged_packets;
                const PacketId id{origin, p.header.sequence, p.header.session};
                staged_.push_back({id, std::move(p), is_scan, std::move(scan), units});
            }
        }
    }
    switch (s) {
    case PacketStatus::Applied: break;
    case PacketStatus::Duplicate: ++stats_.duplicate; break;
    case PacketStatus::Stale: ++stats_.stale; break;
    case PacketStatus::BadTag: ++stats_.bad_tag; break;
    case PacketStatus::Malformed: ++stats_.malformed; break;
    case PacketStatus::WrongVersion: ++stats_.wrong_version; break;
    case PacketStatus::UnknownOrigin: ++stats_.unknown_origin; break;
    case PacketStatus::OwnOrigin: ++stats_.own_origin; break;
    case PacketStatus::WrongResolution: ++stats_.wrong_resolution; break;
    case PacketStatus::Unsupported: ++stats_.unsupported; break;
    case PacketStatus::Overloaded: ++stats_.overloaded; break;
    }
    return s;
}

namespace {
// One voxel's received evidence: a factor and how many copies of it.
struct Copies {
    crm_factor factor;
    double log_ratio;  // log L of the factor (±∞ for 1 − m and m)
    std::uint32_t count;
};

double log_ratio_of(const crm_factor& f) {
    const double a = f.a, b = f.b;
    if (b == 0.0) return std::numeric_limits<double>::infinity();
    if (a + b == 0.0) return -std::numeric_limits<double>::infinity();
    return std::log((a + b) / b);
}

// The order one voxel's received factors are applied in. Packets hold a voxel's factors as a code
// histogram, which has no order (and the sender fills its packets code after code, so one voxel's
// codes may span packets), while the map floors every mass after each factor (crm.md §4, 1e-30 of the
// largest): the order matters. Hundreds of pass-throughs applied before a voxel's returns floor its
// high levels and the returns cannot raise them again, where the sender's map took them interleaved as
// its rays came (a receiver's voxel read 0.99 where the sender's read 0.07). So the factors that lower
// the high levels (L < 1) and those that raise them (L ≥ 1) are spread evenly through the voxel's
// sequence, each group strongest first (a strong pass meets a strong return), each factor's copies
// spread through its group (copy k of n at (k + ½)/n).
void interleave(std::vector<Copies>& copies, std::vector<const crm_factor*>& out) {
    std::sort(copies.begin(), copies.end(), [](const Copies& x, const Copies& y) {
        const bool xl = x.log_ratio < 0.0, yl = y.log_ratio < 0.0;
        if (xl != yl) return xl;
        return xl ? x.log_ratio < y.log_ratio : x.log_ratio > y.log_ratio;  // strongest first
    });
    std::vector<std::pair<double, const crm_factor*>> order, group;
    order.clear();
    for (const bool lowering : {true, false}) {
        group.clear();
        for (const Copies& c : copies)
            if ((c.log_ratio < 0.0) == lowering)
                for (std::uint32_t k = 0; k < c.count; ++k) group.push_back({(double(k) + 0.5) / double(c.count), &c.factor});
        std::stable_sort(group.begin(), group.end(), [](const auto& x, const auto& y) { return x.first < y.first; });
        for (std::size_t i = 0; i < group.size(); ++i) order.push_back({(double(i) + 0.5) / double(group.size()), group[i].second});
    }
    std::stable_sort(order.begin(), order.end(), [](const auto& x, const auto& y) { return x.first < y.first; });
    out.clear();
    for (const auto& o : order) out.push_back(o.second);
}
}  // namespace

IntegrationStats DeltaReceiver::apply() {
    // Taken out first: if the map refuses (its voxel budget) or a scan handler throws, nothing stays
    // staged to be applied a second time.
    std::vector<Staged> staged;
    staged.swap(staged_);
    for (auto& kv : windows_) kv.second.staged = kv.second.staged_packets = 0;
    std::sort(staged.begin(), staged.end(), [](const Staged& x, const Staged& y) { return x.id < y.id; });
    IntegrationStats total;
    // One chunk of factors at a time: apply() never holds more than apply_chunk_factors expanded
    // factors, whatever the packets' counts. The cuts fall at fixed positions of the applied order.
    std::vector<AppliedFactor> factors;
    factors.reserve(std::min<std::size_t>(options_.apply_chunk_factors, 4096));
    auto flush = [&] {
        if (factors.empty()) return;
        total += integrator_.apply_factors(factors.data(), factors.size());
        stats_.factors_applied += factors.size();
        ++stats_.chunks_applied;
        factors.clear();
    };
    last_applied_.clear();
    // Delta packets between two scans are applied together, voxel by voxel (in the order each voxel
    // first appears in the sorted packets), each voxel's factors from all of them interleaved; a packet
    // counts as applied once all of its factors are.
    std::size_t first = 0;
    std::vector<std::vector<Copies>> by_voxel;
    std::vector<VoxelIndex> voxels;
    std::unordered_map<VoxelIndex, std::size_t, VoxelIndexHash> where;
    std::vector<const crm_factor*> order;
    auto apply_deltas = [&](std::size_t end) {
        by_voxel.clear();
        voxels.clear();
        where.clear();
        for (std::size_t n = first; n < end; ++n) {
            const FactorCodec codec(staged[n].delta.header.codec);
            for (const DeltaEntry& e : staged[n].delta.entries) {
                const auto [it, fresh] = where.try_emplace(e.voxel, voxels.size());
                if (fresh) {
                    voxels.push_back(e.voxel);
                    by_voxel.emplace_back();
                }
                const crm_factor f = codec.decode(e.code);
                by_voxel[it->second].push_back({f, log_ratio_of(f), e.count});
            }
        }
        for (std::size_t v = 0; v < voxels.size(); ++v) {
            interleave(by_voxel[v], order);
            for (const crm_factor* f : order) {
                factors.push_back({voxels[v], *f});
                if (factors.size() == options_.apply_chunk_factors) flush();
            }
        }
        flush();
        for (std::size_t n = first; n < end; ++n) {
            last_applied_.push_back(staged[n].id);
            ++stats_.applied;
        }
    };
    for (std::size_t n = 0; n < staged.size(); ++n) {
        if (!staged[n].is_scan) continue;
        apply_deltas(n);
        scan_handler_(staged[n].id.origin, staged[n].scan);
        ++stats_.scans_applied;
        last_applied_.push_back(staged[n].id);
        ++stats_.applied;
        first = n + 1;
    }
    apply_deltas(staged.size());
    return total;
}

}  // namespace exchange
}  // namespace crmap
