// The receiver of the map-sharing protocol (docs/exchange-protocol.md): it authenticates teammates'
// packets (packet.h), applies each one at most once per origin and sender session (replay protection
// by sliding windows, carried across its own restart by saved state), and multiplies their evidence
// into the map: delta packets' factors through Integrator::apply_factors, scan packets through a scan
// handler.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <unordered_map>
#include <vector>

#include "crmap/exchange/codec.h"
#include "crmap/exchange/packet.h"
#include "crmap/integrator.h"

namespace crmap {
namespace exchange {

/// Default of ReceiverOptions::max_staged_factors: four packets of the largest size.
constexpr std::size_t kDefaultMaxStagedFactors = std::size_t(4) * kMaxPacketFactors;
/// Default of ReceiverOptions::apply_chunk_factors.
constexpr std::size_t kDefaultApplyChunkFactors = std::size_t(1) << 16;
/// Largest ReceiverOptions::window.
constexpr std::uint32_t kMaxWindow = std::uint32_t(1) << 20;

/// The receiver's settings.
struct ReceiverOptions {
    std::uint16_t own_origin = 0;
    std::vector<std::uint16_t> team;  ///< origins accepted, not empty (own_origin may be listed: it is dropped)
    std::size_t tag_bytes = 8;
    std::uint32_t window = 4096;      ///< sequence numbers remembered per origin: a power of two in [64, kMaxWindow]
    /// Evidence one origin may have staged (received, not yet applied): factors of delta packets plus
    /// beams of scan packets. A packet that would exceed it is refused as Overloaded and not marked as
    /// seen, so a later copy can still be applied after apply(); a packet larger than the cap is always
    /// refused. Staged memory is bounded by team.size() × this (about 20 B per factor at most).
    std::size_t max_staged_factors = kDefaultMaxStagedFactors;
    /// Packets one origin may have staged (each costs a few hundred bytes of bookkeeping beyond its
    /// entries, whatever it carries); beyond it, Overloaded as above.
    std::size_t max_staged_packets = 4096;
    /// Factors per Integrator::apply_factors call in apply(): bounds the memory apply() expands into.
    std::size_t apply_chunk_factors = kDefaultApplyChunkFactors;
    /// Superseded sessions remembered per origin, in [1, 65535], each with the highest sequence seen in
    /// it: their late packets and replays up to it are Stale, and a packet beyond it resumes the session
    /// (it cannot have been seen). (Forgetting a session at once would let its late packets supersede
    /// its successor.)
    std::size_t retired_sessions = 64;

    void validate() const;
};

/// Counters of a receiver, by PacketStatus.
struct ReceiverStats {
    std::size_t packets = 0, applied = 0, duplicate = 0, stale = 0, bad_tag = 0, malformed = 0, unknown_origin = 0,
                own_origin = 0, wrong_resolution = 0;
    std::size_t factors_applied = 0;
    std::size_t scans_applied = 0, unsupported = 0;
    std::size_t wrong_version = 0, overloaded = 0;
    std::size_t sessions_started = 0;  ///< first packets of a session (an origin's first, or a restart)
    std::size_t sessions_resumed = 0;  ///< packets that made a superseded session current again
    std::size_t chunks_applied = 0;    ///< Integrator::apply_factors calls made by apply()
};

/// Accepts teammates' packets into a map (delta packets, and scan packets through a scan handler).
/// receive() authenticates, parses and deduplicates, then stages the packet. Deduplication is per
/// origin: the origin's current session and a sliding window of `window` sequence numbers below the
/// highest seen (serial-number arithmetic, so sequences wrap). A packet of a session not seen before
/// supersedes the current one (a restarted sender) and starts a fresh window; packets of superseded
/// sessions (the last retired_sessions of them) up to the highest sequence seen in them, and packets
/// older than the window, are dropped as Stale rather than risk a double application. A packet of a
/// superseded session beyond its highest was never seen: it makes that session current again, so a
/// late or replayed packet of an old session cannot lock a live sender out (its next packet resumes
/// it). save_state() / restore_state() carry the windows across the
/// receiver's own restart (docs/exchange-protocol.md gives the rule for persisting them with the map).
///
/// apply() takes the staged packets in (origin, session, sequence) order; the delta packets between two
/// scans are applied voxel by voxel, each voxel's factors from all of them interleaved (those that
/// lower its high levels spread evenly among those that raise them: a code histogram has no order, and
/// the map's mass floor makes the order matter), in chunks of apply_chunk_factors factors through
/// Integrator::apply_factors. The order and the chunks' cuts follow from the sorted packets, so the same
/// set of staged packets, staged in any order and with any duplicates, gives bit-identical beliefs. (Across apply() calls the order of arrival decides the order of the float
/// products: beliefs then agree to rounding, not bit for bit; which packets of a flood are refused as
/// Overloaded also depends on their order of arrival.) Received evidence never reaches the integrator's
/// factor sink, so it is never sent on as one's own.
class DeltaReceiver {
public:
    DeltaReceiver(Integrator& integrator, const ReceiverOptions& options, const TeamKey& key);

    /// Integrates a teammate's scan (scan mode): with the robot's own sensor model, and through
    /// Integrator::integrate(rays, false) so it never reaches the factor sink (policy.h's
    /// scan_integrator makes one). Without one, scan packets are dropped as Unsupported.
    using ScanHandler = std::function<void(std::uint16_t origin, const PlanarScan& scan)>;
    void set_scan_handler(ScanHandler handler) { scan_handler_ = std::move(handler); }

    /// Handles one packet as it came off the link; never throws for bad input.
    PacketStatus receive(const std::uint8_t* data, std::size_t size);
    /// Applies every staged packet as the class comment says (delta packets' factors in chunks of at most
    /// apply_chunk_factors through apply_factors, scans through the scan handler); returns what
    /// apply_factors did. The staged packets are taken out first: if the map refuses a chunk (its voxel
    /// budget) or a scan handler throws, the chunks before it stay applied, the rest is dropped (never
    /// applied twice), and the error propagates; ReceiverStats::applied and last_applied() then count
    /// only the packets all of whose evidence was applied.
    IntegrationStats apply();

    const ReceiverStats& stats() const { return stats_; }
    /// The packets the last apply() applied, in the order applied.
    const std::vector<PacketId>& last_applied() const { return last_applied_; }
    /// Evidence of `origin` staged now (factors and scan beams; never above max_staged_factors).
    std::size_t staged_factors(std::uint16_t origin) const;

    /// The deduplication state of the packets applied so far (sessions, windows, superseded
    /// sessions), as versioned bytes with their own BLAKE2b-256 check. Packets staged but not yet
    /// applied are not in it: received again after a restore, they are applied, unless their session
    /// was superseded meanwhile (then they are Stale; apply() first to lose none). Persist it with the
    /// map, written before the map (write_receiver_state): a crash between the two then loses
    /// evidence, never counts it twice.
    std::vector<std::uint8_t> save_state() const;
    /// Replaces the deduplication state with saved bytes. Throws FormatError (what, at which offset)
    /// for bytes that are not a state of version 1 or 2 or fail their check, ConfigError when the state's
    /// window differs from this receiver's or packets are staged; the receiver is then unchanged.
    void restore_state(const std::uint8_t* data, std::size_t size);

private:
    struct Retired {
        std::uint32_t session = 0;
        std::uint32_t highest = 0;  // the highest sequence seen in it
        bool resumable = true;      // false when restored from a state that did not keep `highest`
    };
    struct Window {
        bool any = false;
        std::uint32_t session = 0;
        std::uint32_t highest = 0;
        std::vector<std::uint64_t> seen;  // bit (sequence mod window) for sequences in (highest − window, highest]
        std::vector<Retired> retired;        // superseded sessions, oldest first
        std::size_t staged = 0;              // factors and beams staged now
        std::size_t staged_packets = 0;
    };
    enum class Seen { Fresh, NewSession, Resumed, Duplicate, Stale };
    Seen classify(const Window& w, std::uint32_t session, std::uint32_t sequence) const;
    void mark(Window& w, Seen how, std::uint32_t session, std::uint32_t sequence) const;

    Integrator& integrator_;
    ReceiverOptions options_;
    TeamKey key_;
    std::uint16_t resolution_ = 0;
    std::unordered_map<std::uint16_t, Window> windows_;
    struct Staged {
        PacketId id;
        DecodedPacket delta;
        bool is_scan = false;
        PlanarScan scan;
        std::size_t units = 0;  // factors or beams, counted against max_staged_factors
    };
    std::vector<Staged> staged_;
    ScanHandler scan_handler_;
    std::vector<PacketId> last_applied_;
    ReceiverStats stats_;
};

/// Writes receiver state bytes (DeltaReceiver::save_state) to `path` atomically: a temporary file in
/// the same directory, fsync, rename over `path`, fsync of the directory. Throws IoError naming the
/// path and the failed step; `path` then still holds its previous content.
void write_receiver_state(const std::string& path, const std::vector<std::uint8_t>& bytes);
/// Default of read_receiver_state's max_bytes: 64 MiB hold some 61,000 origins at the default window
/// and 64 retired sessions (1,100 bytes each), or 509 at the largest window.
constexpr std::size_t kDefaultMaxStateBytes = std::size_t(64) << 20;
/// Reads the bytes write_receiver_state wrote (they are checked by restore_state), at most max_bytes of
/// them. Throws IoError naming the path and what is wrong (cannot open, a directory, larger than
/// max_bytes, a read error), so a wrong path cannot exhaust memory.
std::vector<std::uint8_t> read_receiver_state(const std::string& path, std::size_t max_bytes = kDefaultMaxStateBytes);

}  // namespace exchange
}  // namespace crmap
