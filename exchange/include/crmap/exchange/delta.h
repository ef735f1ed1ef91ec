// Map deltas between robots (docs/exchange-protocol.md): the evidence a robot's own sensors
// produced, as quantised factors in small self-contained authenticated packets, and a receiver that
// applies each packet exactly once.
//
// A CRM update multiplies a belief by a linear factor f(m) ∝ a·m + b; up to scale it is one number, the
// likelihood ratio L = f(1)/f(0) = (a + b)/b, f(m) ∝ 1 + (L − 1)·m. A delta is a multiset of
// (voxel, code of log L). Factors commute, so order does not matter to the model; they are not
// idempotent, so a duplicate must never be applied (sliding-window deduplication per origin and
// sender session; docs/exchange-protocol.md states the replay guarantees and the bounds).
#pragma once

#include <array>
#include <map>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <unordered_map>
#include <vector>

#include "crmap/integrator.h"
#include "crmap/kernels/crm_types.h"
#include "crmap/map.h"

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
    /// log L of a code: −∞ for 0, +∞ for infinite_code(). Throws FormatError for code ≥ num_codes().
    double log_ratio(std::uint32_t code) const;
    /// The factor of a code, scaled so that max(f(0), f(1)) = 1 as K1's are.
    crm_factor decode(std::uint32_t code) const;

private:
    CodecOptions options_;
    double step_ = 0.0;
};

/// A team's shared secret: packets carry a keyed MAC (HMAC-SHA-512-256, libsodium) truncated to
/// tag_bytes.
using TeamKey = std::array<unsigned char, 32>;
/// A key from a passphrase (BLAKE2b of it; for tests and simulations: real teams distribute 32 random
/// bytes).
TeamKey team_key_from_passphrase(const std::string& passphrase);

/// `count` equal quantised factors for one voxel (a bin of its code histogram).
struct DeltaEntry {
    VoxelIndex voxel;
    std::uint32_t code = 0;
    std::uint32_t count = 1;  ///< 1..kMaxEntryCount
};

/// Largest count one entry carries.
constexpr std::uint32_t kMaxEntryCount = 65535;
/// Largest number of factors (the sum of its counts) one packet carries: bounds what a receiver
/// expands a packet into, whoever wrote it.
constexpr std::uint64_t kMaxPacketFactors = std::uint64_t(1) << 20;

/// The packet version this library writes and reads (3: the header carries a sender session). Packets
/// of version 2 (no session) are authenticated but refused as WrongVersion: without a session a
/// receiver cannot tell a restarted sender from a replay (docs/exchange-protocol.md).
constexpr std::uint8_t kPacketVersion = 3;

/// What identifies a packet and how to read it. The resolution tag is the voxel size in tenths of a
/// millimetre: a receiver drops packets of another resolution. A packet is identified by (origin,
/// session, sequence): a sender draws a new session each time it starts, and numbers its packets
/// within the session (serial-number arithmetic, RFC 1982: sequences may wrap from 2^32 − 1 to 0).
struct PacketHeader {
    std::uint16_t origin = 0;
    std::uint32_t session = 0;
    std::uint32_t sequence = 0;
    std::uint16_t resolution_tag = 0;
    CodecOptions codec;
};

/// The resolution tag of a voxel size (throws ConfigError unless it is a positive whole number of tenth
/// millimetres up to 6.5535 m).
std::uint16_t resolution_tag(double voxel_size_m);

/// Largest |voxel index| a delta carries (keys are 21-bit Morton coordinates): ±2^20 voxels, 104 km at
/// 0.1 m.
constexpr std::int32_t kMaxDeltaIndex = (1 << 20) - 1;

/// Encodes one packet: version, header, the first key absolute, Morton-ordered key deltas,
/// frequency-ranked factor codes and counts, Rice-coded with per-packet parameters, then the tag.
/// Entries are sorted into Morton order and equal (voxel, code) entries merged up to kMaxEntryCount.
/// Throws ConfigError for no entries, an index beyond kMaxDeltaIndex, a code beyond the codec, a count
/// outside [1, kMaxEntryCount], more than kMaxPacketFactors factors in all, or tag_bytes outside [4, 32].
std::vector<std::uint8_t> encode_packet(const PacketHeader& header, std::vector<DeltaEntry> entries, const TeamKey& key,
                                        std::size_t tag_bytes);

/// Why a packet was or was not accepted.
enum class PacketStatus {
    Applied,          ///< decoded and staged (receive) or applied
    Duplicate,        ///< this origin and sequence were seen already
    Stale,            ///< older than the deduplication window: could be a duplicate, so dropped
    BadTag,           ///< too short for a tag, or the MAC does not match: forged or corrupted
    Malformed,        ///< authentic but not a valid packet of this version
    WrongVersion,     ///< authentic but of another packet version (kPacketVersion)
    UnknownOrigin,    ///< not in the team
    OwnOrigin,        ///< our own evidence relayed back to us
    WrongResolution,  ///< another voxel size
    Unsupported,      ///< a scan packet, and the receiver has no scan handler
    Overloaded,       ///< its origin's staged evidence would exceed ReceiverOptions::max_staged_factors
};
std::string to_string(PacketStatus status);

/// A decoded packet.
struct DecodedPacket {
    PacketHeader header;
    std::vector<DeltaEntry> entries;  ///< in Morton order, then code order
};

/// Verifies the tag, then parses; never throws for bad input. Returns Applied with `out` filled, or
/// BadTag / WrongVersion / Malformed.
PacketStatus decode_packet(const std::uint8_t* data, std::size_t size, const TeamKey& key, std::size_t tag_bytes,
                           DecodedPacket& out);

/// A planar range scan with the pose it was taken at (scan mode, the pose-graph idea of exchange.md):
/// beam n points at theta_rad + first_angle_rad + n·angle_step_rad from (x_m, y_m) in the plane z = 0.
/// On the wire: positions to 1 mm, angles to 2π/65536 (θ) and 1e-5 rad (beams), ranges to 1 cm as
/// Rice-coded differences of neighbouring beams.
struct PlanarScan {
    double x_m = 0.0, y_m = 0.0, theta_rad = 0.0;
    double first_angle_rad = 0.0, angle_step_rad = 0.0;
    std::vector<double> ranges_m;  ///< finite, in [0, 655.35]
};

/// Encodes a scan packet (the same header and tag as a delta packet, type 1). Throws ConfigError for no
/// beams, a non-finite pose or a range outside [0, 655.35] m.
std::vector<std::uint8_t> encode_scan_packet(const PacketHeader& header, const PlanarScan& scan, const TeamKey& key,
                                             std::size_t tag_bytes);
/// Verifies and parses a scan packet; never throws for bad input (Applied, BadTag, WrongVersion or
/// Malformed).
PacketStatus decode_scan_packet(const std::uint8_t* data, std::size_t size, const TeamKey& key, std::size_t tag_bytes,
                                PacketHeader& header, PlanarScan& out);
/// Whether an authentic-looking packet is a scan packet (its type field; the tag is not checked).
bool is_scan_packet(const std::uint8_t* data, std::size_t size);

/// The sender's settings.
struct SenderOptions {
    std::uint16_t origin = 0;
    double voxel_size_m = 0.1;
    CodecOptions codec;
    std::size_t payload_bytes = 250;  ///< whole packet, tag included (56, 250, 1344 ...); 0: one packet per poll
    std::size_t tag_bytes = 8;
    double budget_bytes_per_s = 0.0;  ///< 0: unlimited; else a token bucket of this rate, one second deep
    double ageing_s = 2.0;            ///< a pending block's priority grows by its weight every ageing_s
    /// This boot's session: 0 draws a random non-zero one at construction (libsodium randombytes), so a
    /// restarted sender is told apart from its earlier life without storing anything. A caller that
    /// gives one must give a different one at every start.
    std::uint32_t session = 0;
    std::uint32_t first_sequence = 0;  ///< the sequence of the session's first packet (any: sequences wrap)
    /// Packets per session, in [1, 2^31]: then the sender draws a new random session. Serial-number
    /// comparison only orders sequences less than 2^31 apart, so a longer session could make a replay of
    /// its own early packets look new.
    std::uint32_t session_packets = std::uint32_t(1) << 31;

    void validate() const;
};

/// Counters of a sender.
struct SenderStats {
    std::size_t factors_added = 0;  ///< factors handed to add() (raw voxel updates)
    std::size_t factors_sent = 0;   ///< factors in packets so far
    std::size_t scans_sent = 0;     ///< scan packets so far
    std::size_t packets_sent = 0;
    std::size_t bytes_sent = 0;
};

/// Aggregates a robot's own factors and emits packets, heaviest evidence first. Pending evidence is an
/// exact histogram of codes per voxel (products of factors do not collapse into one factor,
/// exchange.md). Packets are filled block by block (8³ voxels, Morton order within, so keys are close
/// and deltas short), most evidence per byte first. The sender cannot know a teammate's belief, but a
/// factor with likelihood ratio L moves any belief p by at most KL(p·f/Z ‖ p) = E_q[log f] − log E_p[f]
/// ≤ log max f − log min f = |log L| (f is linear in m), so Σ count·min(|log L|, R) bounds how far a
/// block's pending factors can move a teammate's belief. A block's priority is that bound per pending
/// histogram bin (each bin is one entry on the wire: the greedy order for a byte budget) times
/// 1 + age/ageing_s, the age of its oldest pending factor, so nothing starves.
class DeltaSender {
public:
    DeltaSender(const SenderOptions& options, const TeamKey& key);

    /// Quantises and adds factors (e.g. from an Integrator's FactorSink) at time now_s.
    void add(const AppliedFactor* factors, std::size_t count, double now_s);
    /// Queues a scan in scan mode; scans go before voxel evidence, each in one packet. Throws ConfigError
    /// if it does not fit payload_bytes. A scan sent this way must not also be add()ed (exchange.md:
    /// never both for the same observation).
    void add_scan(const PlanarScan& scan);
    /// The bytes of the scan's packet.
    std::size_t scan_packet_bytes(const PlanarScan& scan) const;
    /// The bytes these factors alone would take in packets of this sender's payload (nothing is queued).
    std::size_t voxel_packet_bytes(const AppliedFactor* factors, std::size_t count) const;
    /// The packets the budget allows at now_s (all pending evidence when unlimited).
    std::vector<std::vector<std::uint8_t>> poll(double now_s);

    std::size_t pending_factors() const { return pending_count_; }
    /// The session the next packet carries.
    std::uint32_t session() const { return session_; }
    const SenderStats& stats() const { return stats_; }
    const FactorCodec& codec() const { return codec_; }

private:
    // Pending evidence of one 8³-voxel block: each voxel's code histogram, (code, count) bins.
    static constexpr int kBlockShift = 9;  // Morton bits of a block
    struct Block {
        std::map<std::uint64_t, std::vector<std::pair<std::uint32_t, std::uint32_t>>> voxels;  // by Morton key
        double weight = 0.0;   // Σ count·min(|log L|, R)
        double since_s = 0.0;  // when its oldest pending factor arrived
        std::size_t factors = 0;
        std::size_t bins = 0;  // histogram bins pending: the entries its packets would carry
    };
    std::vector<std::uint8_t> make_packet(const std::vector<DeltaEntry>& entries);
    PacketHeader next_header() const;
    void packet_sent();  // advances the sequence, and the session after session_packets packets
    double weight_of(std::uint32_t code) const;

    SenderOptions options_;
    TeamKey key_;
    FactorCodec codec_;
    std::uint16_t resolution_ = 0;
    std::unordered_map<std::uint64_t, Block> blocks_;  // by Morton key >> kBlockShift
    std::size_t pending_count_ = 0;
    std::uint32_t session_ = 0, next_sequence_ = 0, session_sent_ = 0;
    std::vector<PlanarScan> scans_;  // queued in scan mode
    double tokens_ = 0.0, last_poll_s_ = 0.0;
    bool polled_ = false;
    SenderStats stats_;
};

/// Default of ReceiverOptions::max_staged_factors: four packets of the largest size.
constexpr std::size_t kDefaultMaxStagedFactors = std::size_t(4) * kMaxPacketFactors;
/// Default of ReceiverOptions::apply_chunk_factors.
constexpr std::size_t kDefaultApplyChunkFactors = std::size_t(1) << 16;
/// Largest ReceiverOptions::window.
constexpr std::uint32_t kMaxWindow = std::uint32_t(1) << 20;

/// The receiver's settings.
struct ReceiverOptions {
    std::uint16_t own_origin = 0;
    std::vector<std::uint16_t> team;  ///< origins accepted (own_origin may be listed: it is dropped)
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
    /// Superseded sessions remembered per origin, in [1, 65535]: their late packets and replays are
    /// Stale. (Forgetting a session at once would let its late packets supersede its successor.)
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
    std::size_t chunks_applied = 0;    ///< Integrator::apply_factors calls made by apply()
};

/// Identifies one packet.
struct PacketId {
    std::uint16_t origin = 0;
    std::uint32_t sequence = 0;
    std::uint32_t session = 0;
    bool operator==(const PacketId& o) const { return origin == o.origin && session == o.session && sequence == o.sequence; }
    bool operator<(const PacketId& o) const {
        if (origin != o.origin) return origin < o.origin;
        return session != o.session ? session < o.session : sequence < o.sequence;
    }
};

/// Accepts teammates' packets into a map (delta packets, and scan packets through a scan handler).
/// receive() authenticates, parses and deduplicates, then stages the packet. Deduplication is per
/// origin: the origin's current session and a sliding window of `window` sequence numbers below the
/// highest seen (serial-number arithmetic, so sequences wrap). A packet of a session not seen before
/// supersedes the current one (a restarted sender) and starts a fresh window; packets of superseded
/// sessions (the last retired_sessions of them) and packets older than the window are dropped as Stale
/// rather than risk a double application. save_state() / restore_state() carry the windows across the
/// receiver's own restart (docs/exchange-protocol.md gives the rule for persisting them with the map).
///
/// apply() multiplies the staged factors into the map in (origin, session, sequence) order, in chunks of
/// apply_chunk_factors factors through Integrator::apply_factors. The chunks are cut from that sorted
/// order, so the same set of staged packets, staged in any order and with any duplicates, gives
/// bit-identical beliefs. (Across apply() calls the order of arrival decides the order of the float
/// products: beliefs then agree to rounding, not bit for bit; which packets of a flood are refused as
/// Overloaded also depends on their order of arrival.) Received evidence never reaches the integrator's
/// factor sink, so it is never sent on as one's own.
class DeltaReceiver {
public:
    DeltaReceiver(Integrator& integrator, const ReceiverOptions& options, const TeamKey& key);

    /// Integrates a teammate's scan (scan mode): with the robot's own sensor model, and through
    /// Integrator::integrate(rays, false) so it never reaches the factor sink. Without one, scan packets
    /// are dropped as Unsupported.
    using ScanHandler = std::function<void(std::uint16_t origin, const PlanarScan& scan)>;
    void set_scan_handler(ScanHandler handler) { scan_handler_ = std::move(handler); }

    /// Handles one packet as it came off the link; never throws for bad input.
    PacketStatus receive(const std::uint8_t* data, std::size_t size);
    /// Applies every staged packet in (origin, session, sequence) order: delta packets' factors in chunks
    /// of at most apply_chunk_factors through apply_factors, scans through the scan handler; returns
    /// what apply_factors did. The staged packets are taken out first: if the map refuses a chunk (its
    /// voxel budget) or a scan handler throws, the chunks before it stay applied, the rest is dropped
    /// (never applied twice), and the error propagates.
    IntegrationStats apply();

    const ReceiverStats& stats() const { return stats_; }
    /// The packets the last apply() applied, in the order applied.
    const std::vector<PacketId>& last_applied() const { return last_applied_; }
    /// Evidence of `origin` staged now (factors and scan beams; never above max_staged_factors).
    std::size_t staged_factors(std::uint16_t origin) const;

    /// The deduplication state of the packets applied so far (sessions, windows, superseded
    /// sessions), as versioned bytes with their own BLAKE2b-256 check. Packets staged but not yet
    /// applied are not in it: received again after a restore, they are applied. Persist it with the
    /// map, written before the map (write_receiver_state): a crash between the two then loses
    /// evidence, never counts it twice.
    std::vector<std::uint8_t> save_state() const;
    /// Replaces the deduplication state with saved bytes. Throws FormatError (what, at which offset)
    /// for bytes that are not a state of this version or fail their check, ConfigError when the state's
    /// window differs from this receiver's or packets are staged; the receiver is then unchanged.
    void restore_state(const std::uint8_t* data, std::size_t size);

private:
    struct Window {
        bool any = false;
        std::uint32_t session = 0;
        std::uint32_t highest = 0;
        std::vector<std::uint64_t> seen;  // bit (sequence mod window) for sequences in (highest − window, highest]
        std::vector<std::uint32_t> retired;  // superseded sessions, oldest first
        std::size_t staged = 0;              // factors and beams staged now
        std::size_t staged_packets = 0;
    };
    enum class Seen { Fresh, NewSession, Duplicate, Stale };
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
/// Reads the bytes write_receiver_state wrote (they are checked by restore_state). Throws IoError.
std::vector<std::uint8_t> read_receiver_state(const std::string& path);

}  // namespace exchange
}  // namespace crmap
