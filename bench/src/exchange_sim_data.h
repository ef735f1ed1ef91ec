// What the exchange simulation needs of a data set (a CARMEN log or the HKU keyframes), and the map
// and rays both the simulation and the message-size table build from it.
#pragma once

#include <cstddef>
#include <memory>
#include <string>
#include <vector>

#include "crmap/bench/exchange_sim.h"
#include "crmap/eval/metrics.h"
#include "crmap/exchange/packet.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/datasets.h"

namespace crmap {
namespace bench {
namespace xsim {

/// The maps every robot (and the joint map) keeps: the voxel size asked for, prior mean 0.1.
MapOptions map_options(double voxel_size_m);
/// The integrator every robot (and the joint map) uses: the cpu backend.
IntegratorOptions cpu_backend();

/// The scans of the CARMEN log options.data names (intel, fr079 or a path): every `every`-th, at most
/// max_scans, of options that passed ExchangeSimOptions::validate (every ≥ 1). Throws ConfigError if
/// none is left, and what read_carmen throws.
std::vector<sensors::CarmenScan> load_carmen_scans(const ExchangeSimOptions& options);

/// One CARMEN scan integrated into `integ` with the logs' LiDAR model (CarmenScan::simulation_lidar_model),
/// reported to its factor sink.
void integrate_carmen_scan(Integrator& integ, const sensors::CarmenScan& scan);

/// A CARMEN scan as a scan packet carries it (ranges capped at the packet's 655.35 m).
exchange::PlanarScan planar_scan_of(const sensors::CarmenScan& scan);

/// The rays of a teammate's scan with this robot's own LiDAR model, in the logs' convention: the first
/// beam at −π/2, as every scan of a CARMEN log has it (the packet carries that angle to 1e-4 rad only).
std::vector<RayInput> received_scan_rays(const exchange::PlanarScan& scan, double voxel_size_m);

/// What the simulation needs of a data set: scan times, an own integration, a scan packet where the
/// data set has one, and ray consistency against held-out scans (every 10th).
class SimData {
public:
    virtual ~SimData() = default;
    virtual std::size_t size() const = 0;
    virtual double time_s(std::size_t k) const = 0;
    /// Scan k integrated into `integ`, reported to its factor sink.
    virtual void integrate(Integrator& integ, std::size_t k) const = 0;
    /// Whether scans travel as scan packets (planar CARMEN scans do; 3-D keyframes do not).
    virtual bool has_scan_packets() const = 0;
    /// Scan k as a scan packet carries it; throws ConfigError where has_scan_packets() is false.
    virtual exchange::PlanarScan planar_scan(std::size_t k) const = 0;
    /// Ray consistency (crm.md §6) of a map against scan k.
    virtual double ray_consistency_of(const eval::OccupancyView& view, std::size_t k) const = 0;

    /// The mean ray consistency against every 10th scan.
    double ray_consistency(const eval::OccupancyView& view) const;
};

/// The data set options.data names: the HKU keyframes for "hku", else a CARMEN log, of options that
/// passed ExchangeSimOptions::validate. Throws ConfigError if it holds no scans, and what its reader throws.
std::unique_ptr<SimData> load_sim_data(const ExchangeSimOptions& options);

}  // namespace xsim
}  // namespace bench
}  // namespace crmap
