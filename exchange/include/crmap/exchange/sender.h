// The sender of the map-sharing protocol (docs/exchange-protocol.md): it accumulates a robot's own
// evidence, as quantised factors (codec.h) and queued scans, and emits packets (packet.h) under a byte
// budget, heaviest evidence first.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <unordered_map>
#include <utility>
#include <vector>

#include "crmap/exchange/codec.h"
#include "crmap/exchange/packet.h"
#include "crmap/integrator.h"
#include "crmap/map.h"

namespace crmap {
namespace exchange {

/// The sender's settings.
struct SenderOptions {
    std::uint16_t origin = 0;
    /// The voxel size of the map whose factors are added: packets carry it, and receivers refuse a
    /// packet of another size. DeltaSender(map, options, key) takes it from the map.
    double voxel_size_m = 0.1;
    CodecOptions codec;
    /// Whole packet, tag included (56, 250, 1344 ...); 0: packets as large as the format allows
    /// (kMaxPacketFactors factors each: a poll of a few thousand voxels is one packet). At least the largest
    /// packet of one entry (validate() names it: 40 bytes with 8 tag bytes and the default codec).
    std::size_t payload_bytes = 250;
    std::size_t tag_bytes = 8;
    double budget_bytes_per_s = 0.0;  ///< 0: unlimited; else a token bucket of this rate, one second deep, full at the first poll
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
    /// Voxels whose rounding the sender carries from one poll() to the next (error feedback, below), at
    /// most: about 50 bytes each, 12.5 MiB at the default. A poll() that finds more (add() may exceed it
    /// between polls) drops the voxels that owe nothing, then keeps three quarters of the bound: those
    /// added to most recently, then those owed the most; the others' rounding (less than half a code
    /// step each) is lost. 0 forgets every voxel's at every poll().
    std::size_t max_owed_voxels = std::size_t(1) << 18;

    void validate() const;
};

/// Counters of a sender.
struct SenderStats {
    std::size_t factors_added = 0;  ///< factors handed to add() (raw voxel updates)
    std::size_t factors_sent = 0;   ///< factors in packets so far
    std::size_t scans_sent = 0;     ///< scan packets so far
    std::size_t packets_sent = 0;
    std::size_t bytes_sent = 0;
    /// Factors add() kept local because their voxel lies beyond the delta range (±2^20 voxels of the
    /// map's origin on an axis: ±105 km at 0.1 m, ±10.5 km at 1 cm), which packets cannot address.
    std::size_t factors_out_of_range = 0;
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
    /// Throws ConfigError for invalid options (SenderOptions::validate).
    DeltaSender(const SenderOptions& options, const TeamKey& key);
    /// The sender of `map`'s evidence: options.voxel_size_m is replaced by the map's, so the two cannot
    /// disagree (packets of a wrong size would be applied at the wrong scale by a receiver of that size).
    DeltaSender(const Map& map, SenderOptions options, const TeamKey& key);

    /// Quantises and adds factors (e.g. from an Integrator's FactorSink) at time now_s, each voxel's
    /// rounding fed into its next factor, in this call or a later one (FactorCodec's error feedback;
    /// across polls up to max_owed_voxels voxels), so weak factors that each code to L = 1 still add
    /// up to codes over many frames instead of being lost one frame at a time. Factors of
    /// voxels beyond the delta range are kept local and counted (SenderStats::factors_out_of_range),
    /// so the map's own integration never fails for them; a factor the codec refuses throws
    /// ConfigError and adds nothing, as does a non-finite now_s.
    void add(const AppliedFactor* factors, std::size_t count, double now_s);
    /// Queues a scan in scan mode; scans go before voxel evidence, each in one packet. Throws ConfigError
    /// if it does not fit payload_bytes. A scan sent this way must not also be add()ed (exchange.md:
    /// never both for the same observation; policy.h's send_own_scan chooses one of the two).
    void add_scan(const PlanarScan& scan);
    /// The bytes of the scan's packet.
    std::size_t scan_packet_bytes(const PlanarScan& scan) const;
    /// The bytes these factors alone would take in packets of this sender's payload (nothing is queued).
    std::size_t voxel_packet_bytes(const AppliedFactor* factors, std::size_t count) const;
    /// The packets the budget allows at now_s (all pending evidence when unlimited). Throws ConfigError
    /// for a non-finite now_s.
    std::vector<std::vector<std::uint8_t>> poll(double now_s);

    std::size_t pending_factors() const { return pending_count_; }
    /// The session the next packet carries.
    std::uint32_t session() const { return session_; }
    const SenderStats& stats() const { return stats_; }
    const FactorCodec& codec() const { return codec_; }
    /// The settings it was made with (session: the one given, 0 if it drew its own).
    const SenderOptions& options() const { return options_; }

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
    // Per voxel (Morton key), the log L its codes owe its factors (error feedback), and the poll it was
    // last added to in (so the least recently added are the ones forgotten beyond max_owed_voxels).
    struct Owed {
        double log_ratio = 0.0;
        std::uint32_t poll = 0;
    };
    std::unordered_map<std::uint64_t, Owed> owed_;
    std::uint32_t polls_ = 0;
    void trim_owed();
    std::size_t pending_count_ = 0;
    std::uint32_t session_ = 0, next_sequence_ = 0, session_sent_ = 0;
    std::vector<PlanarScan> scans_;  // queued in scan mode
    double tokens_ = 0.0, last_poll_s_ = 0.0;
    bool polled_ = false;
    SenderStats stats_;
};

}  // namespace exchange
}  // namespace crmap
