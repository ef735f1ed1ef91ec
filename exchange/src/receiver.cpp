// The receiver (receiver.h): authentication, replay windows per origin and session, staging under
// the caps, and apply() in (origin, session, sequence) order.
#include "crmap/exchange/receiver.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <string>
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
// One entry of a voxel's received evidence: a factor and how many copies of it.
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
// histogram, which has no order, while the map floors every mass after each factor (crm.md §4, 1e-30
// of the largest), so the order matters: hundreds of pass-throughs applied before a voxel's returns
// floor its high levels and the returns cannot raise them again, where the sender's map took them
// interleaved as its rays came (a receiver's voxel read 0.99 where the sender's read 0.07). So the
// factors that lower the high levels (L < 1) and those that raise them (L ≥ 1) are spread evenly
// through the voxel's sequence (the i-th of a group's G copies at (i + ½)/G, the lowering group first
// on a tie), and within a group each entry's copies are spread too (the k-th of its n at (k + ½)/n,
// the stronger entry first on a tie). Streamed by a merge: memory grows with the voxel's entries, not
// its copies. Calls emit(factor) once per copy.
template <class Emit>
void interleave(Copies* entries, std::size_t count, Emit&& emit) {
    std::sort(entries, entries + count, [](const Copies& x, const Copies& y) {
        const bool xl = x.log_ratio < 0.0, yl = y.log_ratio < 0.0;
        if (xl != yl) return xl;
        return xl ? x.log_ratio < y.log_ratio : x.log_ratio > y.log_ratio;  // strongest first
    });
    if (count == 1) {
        for (std::uint32_t k = 0; k < entries[0].count; ++k) emit(entries[0].factor);
        return;
    }
    const std::size_t lowering = std::size_t(std::find_if(entries, entries + count, [](const Copies& c) { return c.log_ratio >= 0.0; }) - entries);
    // A group's entries by their next copy's position, then their rank (strength).
    struct Next {
        double position;
        std::size_t rank;
        std::uint32_t k;
        bool operator>(const Next& o) const { return position != o.position ? position > o.position : rank > o.rank; }
    };
    struct Group {
        std::vector<Next> heap;
        std::uint64_t total = 0, taken = 0;
    } group[2];
    for (std::size_t e = 0; e < count; ++e) {
        Group& g = group[e < lowering ? 0 : 1];
        g.heap.push_back({0.5 / double(entries[e].count), e, 0});
        g.total += entries[e].count;
    }
    for (Group& g : group) std::make_heap(g.heap.begin(), g.heap.end(), std::greater<>());
    for (;;) {
        const bool left[2] = {group[0].taken < group[0].total, group[1].taken < group[1].total};
        if (!left[0] && !left[1]) return;
        const double at[2] = {left[0] ? (double(group[0].taken) + 0.5) / double(group[0].total) : 2.0,
                              left[1] ? (double(group[1].taken) + 0.5) / double(group[1].total) : 2.0};
        Group& g = group[at[0] <= at[1] ? 0 : 1];
        std::pop_heap(g.heap.begin(), g.heap.end(), std::greater<>());
        Next& n = g.heap.back();
        emit(entries[n.rank].factor);
        ++g.taken;
        if (++n.k < entries[n.rank].count) {
            n.position = (double(n.k) + 0.5) / double(entries[n.rank].count);
            std::push_heap(g.heap.begin(), g.heap.end(), std::greater<>());
        } else {
            g.heap.pop_back();
        }
    }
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
    // One chunk of factors at a time: apply() expands at most apply_chunk_factors factors at once,
    // whatever the packets' counts. The cuts fall at fixed positions of the applied order.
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
    // Delta packets between two scans are applied together, voxel by voxel (in voxel order), each
    // voxel's factors from all of them interleaved; a packet counts as applied once all of its factors
    // are. Besides the staged packets this holds one record per staged entry (about 40 bytes).
    struct Entry {
        VoxelIndex voxel;
        std::uint32_t seq;  // its place in the sorted packets: a total order
        Copies copies;
    };
    std::vector<Entry> entries;
    std::vector<Copies> voxel;
    std::size_t first = 0;
    auto apply_deltas = [&](std::size_t end) {
        entries.clear();
        for (std::size_t n = first; n < end; ++n) {
            const FactorCodec codec(staged[n].delta.header.codec);
            for (const DeltaEntry& e : staged[n].delta.entries) {
                const crm_factor f = codec.decode(e.code);
                entries.push_back({e.voxel, std::uint32_t(entries.size()), {f, log_ratio_of(f), e.count}});
            }
        }
        std::sort(entries.begin(), entries.end(), [](const Entry& x, const Entry& y) {
            if (x.voxel.i != y.voxel.i) return x.voxel.i < y.voxel.i;
            if (x.voxel.j != y.voxel.j) return x.voxel.j < y.voxel.j;
            if (x.voxel.k != y.voxel.k) return x.voxel.k < y.voxel.k;
            return x.seq < y.seq;
        });
        for (std::size_t a = 0; a < entries.size();) {
            std::size_t b = a + 1;
            while (b < entries.size() && entries[b].voxel == entries[a].voxel) ++b;
            voxel.clear();
            for (std::size_t e = a; e < b; ++e) voxel.push_back(entries[e].copies);
            const VoxelIndex v = entries[a].voxel;
            interleave(voxel.data(), voxel.size(), [&](const crm_factor& f) {
                factors.push_back({v, f});
                if (factors.size() == options_.apply_chunk_factors) flush();
            });
            a = b;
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
