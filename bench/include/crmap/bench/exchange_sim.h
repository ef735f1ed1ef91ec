// The multi-robot exchange simulation (`crmap exchange-sim`): a CARMEN log (or the HKU keyframes) split
// into K time segments, one per virtual robot. Each robot maps its own scans, sends them (as voxel
// factors or as scan packets, the exchange layer's scan policy) over simulated lossy links to every
// teammate, and applies what arrives; the result compares each robot's map with the joint map of all
// scans. Also the message-size table: every scan of a log as one update, in the formats of
// docs/exchange.md and in crmap's own packets.
#pragma once

#include <cstddef>
#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

namespace crmap {
namespace bench {

struct ExchangeSimOptions {
    /// intel, fr079 (the CARMEN logs under data_dir/laser2d_carmen), hku (the 3-D keyframes under
    /// data_dir/lidar3d_hku1; voxel mode only) or the path of a CARMEN log.
    std::string data = "intel";
    /// The folder holding laser2d_carmen/ and lidar3d_hku1/, resolved by the caller; needed for the
    /// named data sets only.
    std::string data_dir;
    int robots = 3;                   ///< virtual robots, each owning one time segment, in [1, 64]
    std::size_t payload_bytes = 56;   ///< whole packet, tag included; 0: one message per send
    double rate_hz = 3.0;             ///< packets per second per robot (the budget is payload × rate), in [0.001, 1000]
    double loss = 0.4;                ///< loss probability per copy, per receiving robot
    int repeats = 3;                  ///< copies the radio sends of each packet
    double duplicate = 0.05;          ///< probability of an extra delivery (relays)
    double max_delay_s = 1.0;         ///< largest random delay of a copy (s): reordering
    int code_bits = 6;                ///< bits per factor code
    std::size_t tag_bytes = 4;        ///< MAC tag bytes
    double voxel_size_m = 0.1;
    std::size_t every = 1;            ///< use every n-th scan
    std::size_t max_scans = 0;        ///< use at most this many scans; 0: all
    double drain_s = 300.0;           ///< keep sending this long after the last scan (s)
    std::uint64_t seed = 1;           ///< link fault seed
    bool forge = true;                ///< per packet sent, inject a corrupted copy and a forgery to each teammate
    std::string mode = "auto";        ///< voxel, scan, or auto (per scan, whichever is smaller)

    /// Throws ConfigError if robots is outside [1, 64] or rate_hz outside [0.001, 1000] (both functions below
    /// check this first).
    void validate() const;
};

/// One robot's share of the simulation: what it sent and received, and its map against the joint map.
struct ExchangeSimRobot {
    int robot = 0;                          ///< 1..K (its origin id on the links)
    std::size_t scans = 0;                  ///< its own scans (its time segment)
    std::size_t voxel_updates = 0;          ///< factors its own scans produced
    std::size_t bytes_sent = 0, packets_sent = 0;
    double bytes_per_voxel_update = 0.0;    ///< bytes_sent / voxel_updates
    double bytes_per_sent_update = 0.0;     ///< bytes_sent / factors_sent
    std::size_t factors_sent = 0;
    std::size_t factors_unsent = 0;         ///< still pending when the simulation ended
    std::size_t packets_received = 0;       ///< handed to its receiver (forgeries and duplicates included)
    std::size_t scans_sent_as_scans = 0, scans_sent_as_voxels = 0;
    std::string scan_modes;                 ///< per own scan, in order: 's' a scan packet, 'v' voxel factors
    std::size_t scans_applied = 0;          ///< teammates' scan packets integrated
    std::size_t packets_applied = 0, duplicates_dropped = 0, stale = 0;
    std::size_t rejected_bad_tag = 0, rejected_malformed = 0;
    std::size_t duplicate_applications = 0;  ///< packets applied twice (must be 0)
    double mae_vs_joint = 0.0;               ///< mean |mean − joint mean| over the voxels both know
    std::size_t voxels_compared = 0;         ///< voxels both its map and the joint map know
    double joint_voxels_known = 0.0;         ///< voxels_compared / voxels the joint map stores
    double ray_consistency_all_scans = 0.0;  ///< its map against every 10th scan of the whole data set
};

/// The simulation's result: the options it ran with, the team totals and each robot's share.
struct ExchangeSimResult {
    ExchangeSimOptions options;
    std::size_t scans = 0;          ///< scans (or keyframes) used, over all robots
    double simulated_s = 0.0;       ///< simulated time reached
    double bytes_per_voxel_update = 0.0, bytes_per_sent_update = 0.0;
    std::size_t voxel_updates = 0, factors_sent = 0, bytes_sent = 0, packets_sent = 0, packets_applied = 0;
    double packets_applied_fraction = 0.0;  ///< of the packets the links offered (each sent to K − 1 teammates)
    std::size_t packets_rejected = 0;       ///< bad tag, malformed, unknown origin or wrong resolution
    std::size_t forged_or_corrupted_sent = 0;
    std::size_t forged_applied = 0;  ///< applied packets no robot sent (must be 0)
    std::size_t duplicates_dropped = 0, duplicate_applications = 0;
    std::size_t factors_unsent = 0;
    std::size_t scans_sent_as_scans = 0;
    double mae_vs_joint = 0.0;             ///< mean over the robots
    double ray_consistency_mean = 0.0;     ///< mean over the robots
    double ray_consistency_joint = 0.0;    ///< the joint map's
    double joint_voxels_known_mean = 0.0;  ///< mean over the robots
    double wall_s = 0.0;                   ///< wall-clock time of the run, loading included
    std::vector<ExchangeSimRobot> per_robot;
};

/// Runs the simulation. Throws ConfigError for invalid options (validate), a --mode other than voxel,
/// scan or auto (checked before loading anything), a data set without scans, or scan mode on 3-D
/// keyframes; and what the CARMEN and HKU readers, the map and the exchange layer throw.
ExchangeSimResult run_exchange_sim(const ExchangeSimOptions& options);

/// Every scan of a CARMEN log (options.data, every, max_scans) as one update: the bytes each message
/// format takes in all.
struct MessageSizeTable {
    std::string log;  ///< options.data
    std::size_t scans = 0;
    double voxel_size_m = 0.0;
    int code_bits = 0;
    std::size_t tag_bytes = 0;
    std::size_t voxel_updates = 0;  ///< factors the scans' integration produced
    /// Total bytes over all scans.
    double cell_list = 0.0;       ///< 12 B per changed cell (a factor that is not L = 1)
    double bounding_box = 0.0;    ///< 4 B per cell of the changed cells' bounding box + 16 B
    double best_grid = 0.0;       ///< the smaller of the two, per scan
    double pose_graph = 0.0;      ///< 4 B per beam + 12 B
    double scan_mode = 0.0;       ///< crmap's scan packets (scan + pose, one packet)
    double voxel_mode_56 = 0.0, voxel_mode_250 = 0.0, voxel_mode_1344 = 0.0;  ///< crmap's voxel packets of that size
    double voxel_mode_unbounded = 0.0;  ///< crmap's voxel mode, one message per scan
    std::size_t scans_where_scan_mode_is_smaller_than_56B_voxel_mode = 0;
};

/// Builds the message-size table. Throws ConfigError for invalid options (validate) or a log without
/// scans, and what the CARMEN reader and the exchange layer throw.
MessageSizeTable message_size_table(const ExchangeSimOptions& options);

/// The result as the JSON `crmap exchange-sim --json` prints.
nlohmann::json to_json(const ExchangeSimResult& result);

/// The table as the JSON `crmap exchange-sim --table --json` prints.
nlohmann::json to_json(const MessageSizeTable& table);

}  // namespace bench
}  // namespace crmap
