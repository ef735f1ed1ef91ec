// The simulated team of the exchange simulation: the robots with their maps, senders and receivers,
// the lossy links between them, and the loop that runs them in simulated time.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "crmap/bench/exchange_sim.h"
#include "crmap/exchange/channel.h"
#include "crmap/exchange/delta.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "exchange_sim_data.h"

namespace crmap {
namespace bench {
namespace xsim {

/// One virtual robot: its map, its sender and receiver, the scans it owns, and what the report counts.
struct Robot {
    std::unique_ptr<Map> map;
    std::unique_ptr<Integrator> integ;
    std::unique_ptr<exchange::DeltaSender> sender;
    std::unique_ptr<exchange::DeltaReceiver> receiver;
    std::size_t first = 0, next = 0, end = 0;  ///< its scans [first, end); next: the next to take
    double t0 = 0.0;                           ///< the time of its first scan (its segment starts at t = 0)
    std::size_t updates = 0, scans_as_scan = 0, scans_as_voxels = 0;
    std::string scan_modes;  ///< per own scan, in order: 's' sent as a scan packet, 'v' as voxel evidence
    std::vector<AppliedFactor> scan_factors;  ///< the factors of the scan being integrated
    std::set<std::pair<std::uint16_t, std::uint32_t>> applied;  ///< (origin, sequence) of packets applied
    std::size_t duplicate_applications = 0;
};

/// The team and its links: one link per ordered pair of robots, each with its own faults.
struct Team {
    std::vector<Robot> robots;
    std::map<std::pair<int, int>, std::unique_ptr<exchange::LossyChannel>> links;
    double t_last_scan = 0.0;  ///< when the last robot's last scan is taken (each starts its segment at t = 0)
};

/// The mode names of ExchangeSimOptions::mode; throws ConfigError for any other.
exchange::ScanMode scan_mode_of(const std::string& mode);

/// The team of options.robots robots over `scans`: robot r (origin r + 1) owns scans
/// [size·r/K, size·(r + 1)/K); every robot sends to every other over its own lossy link.
void make_robots(Team& team, const SimData& scans, const ExchangeSimOptions& options, const exchange::TeamKey& key);

/// What running the team gave besides the robots' own counts.
struct SimulationRun {
    double simulated_s = 0.0;          ///< simulated time reached
    std::size_t forged_sent = 0;  ///< forged and corrupted packets injected
};

/// Runs the team until every scan is taken and sent (or the drain time is up), then delivers what is
/// still in flight.
SimulationRun simulate(Team& team, const SimData& scans, const ExchangeSimOptions& options);

}  // namespace xsim
}  // namespace bench
}  // namespace crmap
