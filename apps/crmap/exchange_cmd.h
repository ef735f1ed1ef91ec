// crmap exchange-sim: K virtual robots share map deltas over simulated lossy radio links.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

namespace crmap_cli {

struct ExchangeSimOptions {
    std::string data = "intel";       ///< intel, fr079, hku (the 3-D keyframes) or a CARMEN log path
    std::string data_dir;             ///< folder holding laser2d_carmen/, lidar3d_hku1/ (default: $CRMAP_DATA, else ../shared/data)
    int robots = 3;
    std::size_t payload_bytes = 56;   ///< whole packet, tag included
    double rate_hz = 3.0;             ///< packets per second per robot (the budget is payload × rate)
    double loss = 0.4;                ///< per copy, per receiving robot
    int repeats = 3;                  ///< copies of each packet
    double duplicate = 0.05;          ///< extra deliveries by relays
    double max_delay_s = 1.0;         ///< reordering
    int code_bits = 6;
    std::size_t tag_bytes = 4;
    double voxel_size_m = 0.1;
    std::size_t every = 1;            ///< use every n-th scan
    std::size_t max_scans = 0;        ///< 0: all
    double drain_s = 300.0;           ///< keep sending this long after the last scan
    std::uint64_t seed = 1;
    bool forge = true;                ///< inject forged and corrupted packets each tick
    std::string mode = "auto";        ///< voxel, scan, or auto (per scan, whichever is smaller)
    bool json = false;
    bool table = false;               ///< print the message-size table (exchange.md formats) instead
};

int run_exchange_sim(const ExchangeSimOptions& options);

}  // namespace crmap_cli
