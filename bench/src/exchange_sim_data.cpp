#include "exchange_sim_data.h"

#include <algorithm>
#include <cmath>

#include "crmap/errors.h"
#include "crmap/exchange/policy.h"
#include "crmap/sensors/frame.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"

namespace crmap {
namespace bench {
namespace xsim {

namespace {

constexpr double kNoReturnAtM = sensors::CarmenScan::kNoReturnAtM;

std::string log_path(const ExchangeSimOptions& o) {
    if (o.data != "intel" && o.data != "fr079") return o.data;
    if (o.data_dir.empty())
        throw ConfigError("exchange-sim: data set '" + o.data + "' needs the data folder (ExchangeSimOptions::data_dir)");
    if (o.data == "intel") return o.data_dir + "/laser2d_carmen/intel-corrected.log.gz";
    return o.data_dir + "/laser2d_carmen/freiburg-079-corrected.log.gz";
}

// The rays of one CARMEN scan with the logs' LiDAR model.
std::vector<RayInput> carmen_rays(const sensors::CarmenScan& sc, double voxel_size_m) {
    const auto lidar = sensors::CarmenScan::simulation_lidar_model();
    const auto pts = sc.points_world(kNoReturnAtM, lidar.max_range_m);
    std::size_t skipped = 0;
    return sensors::lidar_rays(lidar, PointSpan(pts.data(), pts.size() / 3), sc.origin_world(), voxel_size_m, &skipped);
}

class CarmenData final : public SimData {
public:
    explicit CarmenData(std::vector<sensors::CarmenScan> scans) : scans_(std::move(scans)) {}
    std::size_t size() const override { return scans_.size(); }
    double time_s(std::size_t k) const override { return scans_[k].time_s; }
    void integrate(Integrator& integ, std::size_t k) const override { integrate_carmen_scan(integ, scans_[k]); }
    bool has_scan_packets() const override { return true; }
    exchange::PlanarScan planar_scan(std::size_t k) const override { return planar_scan_of(scans_[k]); }
    double ray_consistency_of(const eval::OccupancyView& view, std::size_t k) const override {
        const auto lidar = sensors::CarmenScan::simulation_lidar_model();
        const auto pts = scans_[k].points_world(kNoReturnAtM, lidar.max_range_m);
        return eval::ray_consistency(view, PointSpan(pts.data(), pts.size() / 3), scans_[k].origin_world(), lidar.max_range_m);
    }

private:
    std::vector<sensors::CarmenScan> scans_;
};

// The HKU keyframes (lidar3d_hku1) as frames of their reader (world points, origin, time, the data
// set's model); every step-th is read, once.
class HkuData final : public SimData {
public:
    HkuData(const std::string& dir, std::size_t step, std::size_t max_scans) {
        const auto seq = sensors::HkuSequence::open(dir);
        std::size_t kept = (seq.size() + step - 1) / step;
        if (max_scans > 0) kept = std::min(kept, max_scans);
        if (kept == 0) throw ConfigError("exchange-sim: " + dir + " holds no keyframes");
        for (std::size_t k = 0; k < kept; ++k) frames_.push_back(seq.frame(k * step));
    }
    std::size_t size() const override { return frames_.size(); }
    double time_s(std::size_t k) const override { return frames_[k].time_s; }
    void integrate(Integrator& integ, std::size_t k) const override { sensors::integrate_frame(integ, frames_[k]); }
    bool has_scan_packets() const override { return false; }
    exchange::PlanarScan planar_scan(std::size_t) const override {
        throw ConfigError("exchange-sim: 3-D keyframes have no scan packet");
    }
    double ray_consistency_of(const eval::OccupancyView& view, std::size_t k) const override {
        const sensors::SensorFrame& f = frames_[k];
        return eval::ray_consistency(view, PointSpan(f.points_world.data(), f.num_points()), f.T_world_sensor.t,
                                     f.lidar.max_range_m);
    }

private:
    std::vector<sensors::SensorFrame> frames_;
};

}  // namespace

MapOptions map_options(double voxel_size_m) {
    MapOptions mo;
    mo.voxel_size_m = voxel_size_m;
    mo.prior_mean = 0.1;
    return mo;
}

IntegratorOptions cpu_backend() {
    IntegratorOptions io;
    io.backend = Backend::Cpu;
    return io;
}

std::vector<sensors::CarmenScan> load_carmen_scans(const ExchangeSimOptions& o) {
    const std::string path = log_path(o);
    const auto all = sensors::read_carmen(path);
    std::vector<sensors::CarmenScan> scans;
    for (std::size_t k = 0; k < all.size() && (o.max_scans == 0 || scans.size() < o.max_scans);
         k += o.every)
        scans.push_back(all[k]);
    if (scans.empty()) throw ConfigError("exchange-sim: " + path + " holds no scans");
    return scans;
}

void integrate_carmen_scan(Integrator& integ, const sensors::CarmenScan& scan) {
    integ.integrate(carmen_rays(scan, integ.map().voxel_size_m()), true);
}

exchange::PlanarScan planar_scan_of(const sensors::CarmenScan& sc) {
    exchange::PlanarScan ps;
    ps.x_m = sc.x_m, ps.y_m = sc.y_m, ps.theta_rad = sc.theta_rad;
    ps.first_angle_rad = -M_PI / 2, ps.angle_step_rad = sc.angle_step_rad;
    for (double r : sc.ranges_m) ps.ranges_m.push_back(std::min(r, 655.35));
    return ps;
}

std::vector<RayInput> received_scan_rays(const exchange::PlanarScan& scan, double voxel_size_m) {
    exchange::PlanarScan logs_convention = scan;
    logs_convention.first_angle_rad = -M_PI / 2;
    const exchange::PlanarScanModel model{sensors::CarmenScan::simulation_lidar_model(), kNoReturnAtM};
    return exchange::planar_scan_rays(logs_convention, model, voxel_size_m);
}

double SimData::ray_consistency(const eval::OccupancyView& view) const {
    double rc = 0.0;
    std::size_t used = 0;
    for (std::size_t k = 0; k < size(); k += 10, ++used) rc += ray_consistency_of(view, k);
    return rc / double(std::max<std::size_t>(1, used));
}

std::unique_ptr<SimData> load_sim_data(const ExchangeSimOptions& o) {
    if (o.data != "hku") return std::make_unique<CarmenData>(load_carmen_scans(o));
    if (o.data_dir.empty())
        throw ConfigError("exchange-sim: data set 'hku' needs the data folder (ExchangeSimOptions::data_dir)");
    return std::make_unique<HkuData>(o.data_dir + "/lidar3d_hku1", o.every, o.max_scans);
}

}  // namespace xsim
}  // namespace bench
}  // namespace crmap
