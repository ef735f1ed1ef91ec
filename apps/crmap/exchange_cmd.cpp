// crmap exchange-sim: a CARMEN log (or the HKU keyframes) split into K time segments, one
// per virtual robot; each robot maps its own scans, sends its factors as delta packets over lossy links to every teammate,
// and applies theirs. Reported against the joint map of all scans.
#include "exchange_cmd.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <random>
#include <set>
#include <sstream>

#include "common.h"
#include "demo.h"
#include "crmap/errors.h"
#include "crmap/eval/metrics.h"
#include "crmap/exchange/channel.h"
#include "crmap/exchange/delta.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/lidar.h"

namespace crmap_cli {
namespace {

using json = nlohmann::json;
namespace ex = crmap::exchange;

constexpr double kNoReturnAtM = crmap::sensors::CarmenScan::kNoReturnAtM;

std::string log_path(const ExchangeSimOptions& o) {
    if (o.data == "intel") return resolve_data_dir(o.data_dir) + "/laser2d_carmen/intel-corrected.log.gz";
    if (o.data == "fr079") return resolve_data_dir(o.data_dir) + "/laser2d_carmen/freiburg-079-corrected.log.gz";
    return o.data;
}

std::vector<crmap::sensors::CarmenScan> load_scans(const ExchangeSimOptions& o) {
    const auto all = crmap::sensors::read_carmen(log_path(o));
    std::vector<crmap::sensors::CarmenScan> scans;
    for (std::size_t k = 0; k < all.size() && (o.max_scans == 0 || scans.size() < o.max_scans); k += std::max<std::size_t>(1, o.every))
        scans.push_back(all[k]);
    if (scans.empty()) throw crmap::ConfigError("exchange-sim: " + log_path(o) + " holds no scans");
    return scans;
}

crmap::IntegratorOptions cpu_backend() {
    crmap::IntegratorOptions io;
    io.backend = crmap::Backend::Cpu;
    return io;
}

crmap::MapOptions map_options(double voxel) {
    crmap::MapOptions mo;
    mo.voxel_size_m = voxel;
    mo.prior_mean = 0.1;
    return mo;
}

// The rays of one scan with the logs' LiDAR model.
std::vector<crmap::RayInput> carmen_rays(const crmap::sensors::CarmenScan& sc, double voxel_size_m) {
    const auto lidar = crmap::sensors::CarmenScan::simulation_lidar_model();
    const auto pts = sc.points_world(kNoReturnAtM, lidar.max_range_m);
    std::size_t skipped = 0;
    return crmap::sensors::lidar_rays(lidar, crmap::PointSpan(pts.data(), pts.size() / 3), sc.origin_world(), voxel_size_m,
                                      &skipped);
}

// One of this robot's own scans, reported to its factor sink.
void integrate(crmap::Integrator& integ, const crmap::sensors::CarmenScan& sc) {
    integ.integrate(carmen_rays(sc, integ.map().voxel_size_m()), true);
}

ex::PlanarScan planar(const crmap::sensors::CarmenScan& sc) {
    ex::PlanarScan ps;
    ps.x_m = sc.x_m, ps.y_m = sc.y_m, ps.theta_rad = sc.theta_rad;
    ps.first_angle_rad = -M_PI / 2, ps.angle_step_rad = sc.angle_step_rad;
    for (double r : sc.ranges_m) ps.ranges_m.push_back(std::min(r, 655.35));
    return ps;
}

// The rays of a teammate's scan with this robot's own LiDAR model, in the logs' convention (the first
// beam at −π/2, as every scan of a CARMEN log has it).
std::vector<crmap::RayInput> received_rays(const ex::PlanarScan& ps, double voxel_size_m) {
    crmap::sensors::CarmenScan sc;
    sc.x_m = ps.x_m, sc.y_m = ps.y_m, sc.theta_rad = ps.theta_rad, sc.angle_step_rad = ps.angle_step_rad;
    sc.ranges_m = ps.ranges_m;
    return carmen_rays(sc, voxel_size_m);
}

double mean_of(const std::vector<double>& v) {
    double s = 0.0;
    for (double x : v) s += x;
    return v.empty() ? 0.0 : s / double(v.size());
}

// ---------------------------------------------------------------------------------------------------
// What the simulation needs of a data set: scan times, an own integration, a scan packet where the
// data set has one, and ray consistency against held-out scans (every 10th).

class SimData {
public:
    virtual ~SimData() = default;
    virtual std::size_t size() const = 0;
    virtual double time_s(std::size_t k) const = 0;
    virtual void integrate(crmap::Integrator& integ, std::size_t k) const = 0;
    /// Whether scans travel as scan packets (planar CARMEN scans do; 3-D keyframes do not).
    virtual bool has_scan_packets() const = 0;
    virtual ex::PlanarScan planar_scan(std::size_t k) const = 0;
    /// Ray consistency (crm.md §6) of a map against scan k.
    virtual double ray_consistency_of(const crmap::eval::OccupancyView& view, std::size_t k) const = 0;

    /// The mean ray consistency against every 10th scan.
    double ray_consistency(const crmap::eval::OccupancyView& view) const {
        double rc = 0.0;
        std::size_t used = 0;
        for (std::size_t k = 0; k < size(); k += 10, ++used) rc += ray_consistency_of(view, k);
        return rc / double(std::max<std::size_t>(1, used));
    }
};

class CarmenData final : public SimData {
public:
    explicit CarmenData(std::vector<crmap::sensors::CarmenScan> scans) : scans_(std::move(scans)) {}
    std::size_t size() const override { return scans_.size(); }
    double time_s(std::size_t k) const override { return scans_[k].time_s; }
    void integrate(crmap::Integrator& integ, std::size_t k) const override { crmap_cli::integrate(integ, scans_[k]); }
    bool has_scan_packets() const override { return true; }
    ex::PlanarScan planar_scan(std::size_t k) const override { return planar(scans_[k]); }
    double ray_consistency_of(const crmap::eval::OccupancyView& view, std::size_t k) const override {
        const auto lidar = crmap::sensors::CarmenScan::simulation_lidar_model();
        const auto pts = scans_[k].points_world(kNoReturnAtM, lidar.max_range_m);
        return crmap::eval::ray_consistency(view, crmap::PointSpan(pts.data(), pts.size() / 3), scans_[k].origin_world(),
                                            lidar.max_range_m);
    }

private:
    std::vector<crmap::sensors::CarmenScan> scans_;
};

// The HKU keyframes (lidar3d_hku1) with the LiDAR model of `crmap demo`; clouds are read once.
class HkuData final : public SimData {
public:
    HkuData(const std::string& dir, std::size_t every, std::size_t max_scans) {
        const auto seq = crmap::sensors::HkuSequence::open(dir);
        for (std::size_t k = 0; k < seq.size() && (max_scans == 0 || clouds_.size() < max_scans); k += std::max<std::size_t>(1, every)) {
            clouds_.push_back(seq.points_world(k));
            origins_.push_back(seq[k].origin_world);
            times_.push_back(seq[k].time_s);
        }
        if (clouds_.empty()) throw crmap::ConfigError("exchange-sim: " + dir + " holds no keyframes");
        const DemoOptions demo;  // the model `crmap demo` maps these keyframes with
        lidar_.sigma_m = demo.sigma_m;
        lidar_.max_range_m = demo.max_range_m;
        lidar_.spurious_rate = demo.spurious_rate;
    }
    std::size_t size() const override { return clouds_.size(); }
    double time_s(std::size_t k) const override { return times_[k]; }
    void integrate(crmap::Integrator& integ, std::size_t k) const override {
        crmap::sensors::integrate_points(integ, crmap::PointSpan(clouds_[k].xyz.data(), clouds_[k].size()), origins_[k], lidar_);
    }
    bool has_scan_packets() const override { return false; }
    ex::PlanarScan planar_scan(std::size_t) const override {
        throw crmap::ConfigError("exchange-sim: 3-D keyframes have no scan packet");
    }
    double ray_consistency_of(const crmap::eval::OccupancyView& view, std::size_t k) const override {
        return crmap::eval::ray_consistency(view, crmap::PointSpan(clouds_[k].xyz.data(), clouds_[k].size()), origins_[k],
                                            lidar_.max_range_m);
    }

private:
    std::vector<crmap::sensors::PointCloudXYZ> clouds_;
    std::vector<crmap::Vec3> origins_;
    std::vector<double> times_;
    crmap::sensors::LidarModel lidar_;
};

std::unique_ptr<SimData> load_sim_data(const ExchangeSimOptions& o) {
    if (o.data == "hku") return std::make_unique<HkuData>(resolve_data_dir(o.data_dir) + "/lidar3d_hku1", o.every, o.max_scans);
    return std::make_unique<CarmenData>(load_scans(o));
}

// ---------------------------------------------------------------------------------------------------
// The message-size table: every scan of the log as one update, in the formats of exchange.md and ours.

int run_table(const ExchangeSimOptions& o) {
    const auto scans = load_scans(o);
    crmap::Map map(map_options(o.voxel_size_m));
    crmap::Integrator integ(map);
    std::vector<crmap::AppliedFactor> factors;
    integ.set_factor_sink([&](const crmap::AppliedFactor* f, std::size_t n) { factors.insert(factors.end(), f, f + n); });
    const ex::TeamKey key = ex::team_key_from_passphrase("crmap exchange-sim");
    struct Sizes {
        double cell_list = 0, bounding_box = 0, best_grid = 0, pose_graph = 0, scan_mode = 0, updates = 0;
        std::map<std::size_t, double> voxel_mode;  // by payload
    } total;
    const std::vector<std::size_t> payloads = {56, 250, 1344, 0};
    std::uint32_t seq = 0;
    std::size_t scan_chosen = 0;
    const ex::FactorCodec codec(ex::CodecOptions{o.code_bits, 8.0});
    for (const auto& sc : scans) {
        factors.clear();
        integrate(integ, sc);
        // Changed cells: voxels with a factor that is not L = 1 (a CRM update).
        std::set<std::tuple<int, int, int>> changed;
        int i0 = 1 << 30, i1 = -(1 << 30), j0 = 1 << 30, j1 = -(1 << 30);
        for (const auto& f : factors) {
            if (codec.encode(f.factor) == codec.unit_code()) continue;
            changed.insert({f.voxel.i, f.voxel.j, f.voxel.k});
            i0 = std::min(i0, f.voxel.i), i1 = std::max(i1, f.voxel.i), j0 = std::min(j0, f.voxel.j), j1 = std::max(j1, f.voxel.j);
        }
        const double n = double(changed.size());
        const double cell_list = 12.0 * n;
        const double box = changed.empty() ? 16.0 : 4.0 * double(i1 - i0 + 1) * double(j1 - j0 + 1) + 16.0;
        total.cell_list += cell_list;
        total.bounding_box += box;
        total.best_grid += std::min(cell_list, box);
        total.pose_graph += 4.0 * double(sc.ranges_m.size()) + 12.0;
        total.updates += double(factors.size());
        double voxel_56 = 0.0;
        for (std::size_t payload : payloads) {
            ex::SenderOptions so;
            so.origin = 1;
            so.voxel_size_m = o.voxel_size_m;
            so.codec.code_bits = o.code_bits;
            so.tag_bytes = o.tag_bytes;
            so.payload_bytes = payload;
            ex::DeltaSender s(so, key);
            s.add(factors.data(), factors.size(), 0.0);
            s.poll(0.0);
            total.voxel_mode[payload] += double(s.stats().bytes_sent);
            if (payload == 56) voxel_56 = double(s.stats().bytes_sent);
        }
        const ex::PlanarScan ps = planar(sc);
        ex::PacketHeader h;
        h.origin = 1, h.sequence = seq++, h.resolution_tag = ex::resolution_tag(o.voxel_size_m);
        const double scan_bytes = double(ex::encode_scan_packet(h, ps, key, o.tag_bytes).size());
        total.scan_mode += scan_bytes;
        scan_chosen += scan_bytes < voxel_56;
    }
    const double k = double(scans.size());
    json j = {{"log", o.data}, {"scans", scans.size()}, {"voxel_size_m", o.voxel_size_m}, {"code_bits", o.code_bits},
              {"tag_bytes", o.tag_bytes}, {"voxel_updates", total.updates},
              {"bytes_total", {{"cell_list", total.cell_list}, {"bounding_box", total.bounding_box}, {"best_grid", total.best_grid},
                               {"pose_graph", total.pose_graph}, {"scan_mode", total.scan_mode},
                               {"voxel_mode_56", total.voxel_mode[56]}, {"voxel_mode_250", total.voxel_mode[250]},
                               {"voxel_mode_1344", total.voxel_mode[1344]}, {"voxel_mode_unbounded", total.voxel_mode[0]}}},
              {"scans_where_scan_mode_is_smaller_than_56B_voxel_mode", scan_chosen}};
    if (o.json) {
        std::printf("%s\n", j.dump().c_str());
        return 0;
    }
    auto row = [&](const char* name, double bytes) {
        std::printf("| %s | %s | %.0f | %.3f |\n", name, human_bytes(bytes).c_str(), bytes / k, bytes / total.updates);
    };
    std::printf("%s: %zu scans at %.2g m, %.0f voxel updates (%d-bit codes, %zu-byte tags)\n\n", o.data.c_str(), scans.size(),
                o.voxel_size_m, total.updates, o.code_bits, o.tag_bytes);
    std::printf("| format | total | average bytes per scan | bytes per voxel update |\n|---|---|---|---|\n");
    row("CellList (12 B per changed cell)", total.cell_list);
    row("BoundingBox (4 B per box cell + 16 B)", total.bounding_box);
    row("BestGrid (the smaller)", total.best_grid);
    row("PoseGraph (4 B per beam + 12 B)", total.pose_graph);
    row("crmap voxel mode, 56 B packets", total.voxel_mode[56]);
    row("crmap voxel mode, 250 B packets", total.voxel_mode[250]);
    row("crmap voxel mode, 1344 B packets", total.voxel_mode[1344]);
    row("crmap voxel mode, one message per scan", total.voxel_mode[0]);
    row("crmap scan mode (scan + pose, one packet)", total.scan_mode);
    std::printf("\nScan mode is smaller than 56 B voxel packets for %zu of %zu scans.\n", scan_chosen, scans.size());
    return 0;
}

// ---------------------------------------------------------------------------------------------------
// The simulation

ex::ScanMode scan_mode_of(const std::string& mode) {
    if (mode == "voxel") return ex::ScanMode::Voxel;
    if (mode == "scan") return ex::ScanMode::Scan;
    if (mode == "auto") return ex::ScanMode::Auto;
    throw crmap::ConfigError("exchange-sim: --mode must be voxel, scan or auto, got '" + mode + "'");
}

// One virtual robot: its map, its sender and receiver, the scans it owns, and what the report counts.
struct Robot {
    std::unique_ptr<crmap::Map> map;
    std::unique_ptr<crmap::Integrator> integ;
    std::unique_ptr<ex::DeltaSender> sender;
    std::unique_ptr<ex::DeltaReceiver> receiver;
    std::size_t first = 0, next = 0, end = 0;
    double t0 = 0.0;
    std::size_t updates = 0, scans_as_scan = 0, scans_as_voxels = 0;
    std::string scan_modes;  // per own scan, in order: 's' sent as a scan packet, 'v' as voxel evidence
    std::vector<crmap::AppliedFactor> scan_factors;  // the factors of the scan being integrated
    std::set<std::pair<std::uint16_t, std::uint32_t>> applied;
    std::size_t duplicate_applications = 0;
};

// The team and its links: one link per ordered pair of robots, each with its own faults.
struct Team {
    std::vector<Robot> robots;
    std::map<std::pair<int, int>, std::unique_ptr<ex::LossyChannel>> links;
    double t_last_scan = 0.0;  // when the last robot's last scan is taken (each starts its segment at t = 0)
};

// Robot r (origin r + 1) owns scans [size·r/K, size·(r + 1)/K).
void make_robots(Team& team, const SimData& scans, const ExchangeSimOptions& o, const ex::TeamKey& key) {
    const int K = o.robots;
    std::vector<std::uint16_t> origins;
    for (int r = 0; r < K; ++r) origins.push_back(std::uint16_t(r + 1));
    team.robots = std::vector<Robot>(static_cast<std::size_t>(K));
    for (int r = 0; r < K; ++r) {
        Robot& R = team.robots[std::size_t(r)];
        R.map = std::make_unique<crmap::Map>(map_options(o.voxel_size_m));
        R.integ = std::make_unique<crmap::Integrator>(*R.map, cpu_backend());
        ex::SenderOptions so;
        so.origin = std::uint16_t(r + 1);
        so.voxel_size_m = o.voxel_size_m;
        so.codec.code_bits = o.code_bits;
        so.payload_bytes = o.payload_bytes;
        so.tag_bytes = o.tag_bytes;
        so.budget_bytes_per_s = double(o.payload_bytes == 0 ? 1344 : o.payload_bytes) * o.rate_hz;
        R.sender = std::make_unique<ex::DeltaSender>(so, key);
        ex::ReceiverOptions ro;
        ro.own_origin = std::uint16_t(r + 1);
        ro.team = origins;
        ro.tag_bytes = o.tag_bytes;
        R.receiver = std::make_unique<ex::DeltaReceiver>(*R.integ, ro, key);
        R.first = R.next = scans.size() * std::size_t(r) / std::size_t(K);
        R.end = scans.size() * std::size_t(r + 1) / std::size_t(K);
        R.t0 = R.next < R.end ? scans.time_s(R.next) : 0.0;
        if (R.next < R.end) team.t_last_scan = std::max(team.t_last_scan, scans.time_s(R.end - 1) - R.t0);
        R.integ->set_factor_sink([&R](const crmap::AppliedFactor* f, std::size_t n) {
            R.updates += n;
            R.scan_factors.insert(R.scan_factors.end(), f, f + n);
        });
        const double voxel = R.map->voxel_size_m();
        R.receiver->set_scan_handler(
            ex::scan_integrator(*R.integ, [voxel](std::uint16_t, const ex::PlanarScan& ps) { return received_rays(ps, voxel); }));
    }
    for (int a = 0; a < K; ++a)
        for (int b = 0; b < K; ++b)
            if (a != b) {
                ex::ChannelOptions co;
                co.loss = o.loss;
                co.repeats = o.repeats;
                co.duplicate = o.duplicate;
                co.max_delay_s = o.max_delay_s;
                co.seed = o.seed * 1000003u + std::uint64_t(a) * 131u + std::uint64_t(b);
                team.links[{a, b}] = std::make_unique<ex::LossyChannel>(co);
            }
}

// The robot's scans taken by simulated time t, each integrated and handed to its sender as the scan
// policy chooses (exchange.md: as its factors or as itself, never both).
void take_own_scans(Robot& R, const SimData& scans, const ex::ScanPolicyOptions& policy, double t) {
    while (R.next < R.end && scans.time_s(R.next) - R.t0 <= t) {
        const std::size_t k = R.next++;
        R.scan_factors.clear();
        scans.integrate(*R.integ, k);
        const bool planar = scans.has_scan_packets() && policy.mode != ex::ScanMode::Voxel;
        const ex::PlanarScan ps = planar ? scans.planar_scan(k) : ex::PlanarScan{};
        const ex::ScanChoice choice =
            ex::send_own_scan(*R.sender, planar ? &ps : nullptr, R.scan_factors.data(), R.scan_factors.size(), t, policy);
        if (choice.as_scan_packet()) {
            ++R.scans_as_scan;
            R.scan_modes += 's';
        } else {
            ++R.scans_as_voxels;
            R.scan_modes += 'v';
        }
    }
}

// Injects faults an attacker or a bad radio would: a corrupted copy of each packet and a forgery under
// another key, to every teammate. Returns the packets injected.
class Forger {
public:
    explicit Forger(const ExchangeSimOptions& o)
        : rng_(o.seed ^ 0x5eedULL), wrong_key_(ex::team_key_from_passphrase("not the team")), o_(o) {}

    std::size_t inject(Team& team, int r, const std::vector<std::uint8_t>& pkt, double t) {
        if (!o_.forge || pkt.empty()) return 0;
        auto bad = pkt;
        bad[rng_() % bad.size()] ^= std::uint8_t(1u << (rng_() % 8));
        ex::PacketHeader h;
        h.origin = std::uint16_t(r + 1), h.sequence = std::uint32_t(rng_()), h.resolution_tag = ex::resolution_tag(o_.voxel_size_m);
        const auto forged = ex::encode_packet(h, {{{0, 0, 0}, 0, 100}}, wrong_key_, o_.tag_bytes);
        std::size_t sent = 0;
        for (int q = 0; q < o_.robots; ++q)
            if (q != r) {
                team.links[{r, q}]->send(bad, t);
                team.links[{r, q}]->send(forged, t);
                sent += 2;
            }
        return sent;
    }

private:
    std::mt19937_64 rng_;
    ex::TeamKey wrong_key_;
    const ExchangeSimOptions& o_;
};

// Robot q takes what its links delivered by t, applies it, and counts any packet applied twice.
void deliver(Team& team, int q, double t) {
    Robot& Q = team.robots[std::size_t(q)];
    std::vector<std::vector<std::uint8_t>> arrived;
    for (int r = 0; r < int(team.robots.size()); ++r)
        if (r != q)
            for (auto& pkt : team.links[{r, q}]->receive(t)) arrived.push_back(std::move(pkt));
    for (const auto& id : ex::receive_and_apply(*Q.receiver, arrived).applied)
        if (!Q.applied.insert({id.origin, id.sequence}).second) ++Q.duplicate_applications;
}

// Runs the team until every scan is taken and sent (or the drain time is up), then delivers what is
// still in flight. Returns the simulated time reached and counts the injected packets.
double simulate(Team& team, const SimData& scans, const ExchangeSimOptions& o, std::size_t& forged_sent) {
    const int K = o.robots;
    const ex::ScanPolicyOptions policy{scan_mode_of(o.mode)};
    Forger forger(o);
    const double dt = 1.0 / o.rate_hz;
    double t = 0.0;
    for (;; t += dt) {
        bool busy = false;
        for (int r = 0; r < K; ++r) {
            Robot& R = team.robots[std::size_t(r)];
            take_own_scans(R, scans, policy, t);
            busy = busy || R.next < R.end || R.sender->pending_factors() > 0;
            for (const auto& pkt : R.sender->poll(t)) {
                for (int q = 0; q < K; ++q)
                    if (q != r) team.links[{r, q}]->send(pkt, t);
                forged_sent += forger.inject(team, r, pkt, t);
            }
        }
        for (int q = 0; q < K; ++q) deliver(team, q, t);
        if ((!busy && t > team.t_last_scan + o.max_delay_s + dt) || t > team.t_last_scan + o.drain_s) break;
    }
    for (int q = 0; q < K; ++q) deliver(team, q, 1e300);
    return t;
}

// The report: per robot and in all, against the joint map of every scan.
json sim_report(const Team& team, const SimData& scans, const ExchangeSimOptions& o, double t, std::size_t forged_sent,
                Clock::time_point t_start) {
    const int K = o.robots;
    crmap::Map joint(map_options(o.voxel_size_m));
    {
        crmap::Integrator ji(joint, cpu_backend());
        for (std::size_t k = 0; k < scans.size(); ++k) scans.integrate(ji, k);
    }
    const auto joint_view = crmap::eval::view_of(joint);
    json per_robot = json::array();
    std::size_t bytes = 0, packets = 0, applied = 0, rejected = 0, duplicates_dropped = 0, dup_apps = 0, updates = 0, pending = 0;
    std::size_t sent_factors = 0, as_scan = 0;
    // An applied packet that no robot sent (its sequence beyond its origin's count) would be a forgery.
    std::size_t forged_applied = 0;
    for (const Robot& Q : team.robots)
        for (const auto& id : Q.applied)
            if (id.first == 0 || id.first > K || id.second >= team.robots[std::size_t(id.first - 1)].sender->stats().packets_sent)
                ++forged_applied;
    std::vector<double> maes, rcs, coverage;
    for (int r = 0; r < K; ++r) {
        const Robot& R = team.robots[std::size_t(r)];
        const auto view = crmap::eval::view_of(*R.map);
        const auto voxels = crmap::eval::common_known_voxels({view.get(), joint_view.get()});
        const auto e = crmap::eval::error_stats(*view, voxels, [&](const crmap::VoxelIndex& v) { return joint_view->at(v).mean; });
        const double rc = scans.ray_consistency(*view);
        const auto& ss = R.sender->stats();
        const auto& rs = R.receiver->stats();
        const std::size_t rej = rs.bad_tag + rs.malformed + rs.unknown_origin + rs.wrong_resolution;
        maes.push_back(e.mae);
        rcs.push_back(rc);
        coverage.push_back(double(voxels.size()) / double(std::max<std::size_t>(1, joint.num_voxels())));
        bytes += ss.bytes_sent, packets += ss.packets_sent, applied += rs.applied, rejected += rej, sent_factors += ss.factors_sent;
        duplicates_dropped += rs.duplicate, dup_apps += R.duplicate_applications, updates += R.updates;
        pending += R.sender->pending_factors();
        as_scan += R.scans_as_scan;
        per_robot.push_back({{"robot", r + 1}, {"scans", R.end - R.first}, {"voxel_updates", R.updates},
                             {"bytes_sent", ss.bytes_sent}, {"packets_sent", ss.packets_sent},
                             {"bytes_per_voxel_update", double(ss.bytes_sent) / double(std::max<std::size_t>(1, R.updates))},
                             {"bytes_per_sent_update", double(ss.bytes_sent) / double(std::max<std::size_t>(1, ss.factors_sent))},
                             {"factors_sent", ss.factors_sent},
                             {"factors_unsent", R.sender->pending_factors()}, {"packets_received", rs.packets},
                             {"scans_sent_as_scans", R.scans_as_scan}, {"scans_sent_as_voxels", R.scans_as_voxels},
                             {"scan_modes", R.scan_modes},
                             {"scans_applied", rs.scans_applied},
                             {"packets_applied", rs.applied}, {"duplicates_dropped", rs.duplicate}, {"stale", rs.stale},
                             {"rejected_bad_tag", rs.bad_tag}, {"rejected_malformed", rs.malformed},
                             {"duplicate_applications", R.duplicate_applications}, {"mae_vs_joint", e.mae},
                             {"voxels_compared", voxels.size()}, {"joint_voxels_known", coverage.back()},
                             {"ray_consistency_all_scans", rc}});
    }
    // Packets the links offered: every packet sent, to each of the K − 1 teammates.
    const double offered = double(packets) * double(std::max(0, K - 1));
    const double rc_joint = scans.ray_consistency(*joint_view);
    return {{"log", o.data}, {"scans", scans.size()}, {"robots", K}, {"payload_bytes", o.payload_bytes}, {"rate_hz", o.rate_hz},
            {"loss", o.loss}, {"repeats", o.repeats}, {"duplicate", o.duplicate}, {"max_delay_s", o.max_delay_s},
            {"code_bits", o.code_bits}, {"tag_bytes", o.tag_bytes}, {"voxel_size_m", o.voxel_size_m},
            {"simulated_s", t}, {"bytes_per_voxel_update", double(bytes) / double(std::max<std::size_t>(1, updates))},
            {"bytes_per_sent_update", double(bytes) / double(std::max<std::size_t>(1, sent_factors))},
            {"voxel_updates", updates}, {"factors_sent", sent_factors}, {"bytes_sent", bytes}, {"packets_sent", packets}, {"packets_applied", applied},
            {"packets_applied_fraction", offered > 0 ? double(applied) / offered : 1.0},
            {"packets_rejected", rejected}, {"forged_or_corrupted_sent", forged_sent}, {"forged_applied", forged_applied},
            {"duplicates_dropped", duplicates_dropped}, {"duplicate_applications", dup_apps},
            {"factors_unsent", pending}, {"mode", o.mode}, {"scans_sent_as_scans", as_scan}, {"mae_vs_joint", mean_of(maes)},
            {"ray_consistency_mean", mean_of(rcs)}, {"ray_consistency_joint", rc_joint},
            {"joint_voxels_known_mean", mean_of(coverage)}, {"wall_s", seconds_since(t_start)}, {"per_robot", per_robot}};
}

void print_sim_report(const json& j, const ExchangeSimOptions& o) {
    std::printf("%s: %zu scans, %d robots, %zu-byte packets at %.3g Hz, loss %.0f %% per copy, %d copies, %d-bit codes, "
                "%s mode (%zu scans sent as scans)\n\n",
                o.data.c_str(), j["scans"].get<std::size_t>(), o.robots, o.payload_bytes, o.rate_hz, 100.0 * o.loss, o.repeats,
                o.code_bits, o.mode.c_str(), j["scans_sent_as_scans"].get<std::size_t>());
    std::printf("| robot | scans | bytes sent | bytes per voxel update (all / sent) | packets applied / received | duplicates dropped | "
                "rejected | unsent factors | MAE vs joint | ray consistency |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for (const auto& pr : j["per_robot"])
        std::printf("| %d | %zu | %s | %.3f / %.3f | %zu / %zu | %zu | %zu | %zu | %.4f | %.3f |\n", pr["robot"].get<int>(),
                    pr["scans"].get<std::size_t>(), human_bytes(pr["bytes_sent"].get<double>()).c_str(),
                    pr["bytes_per_voxel_update"].get<double>(), pr["bytes_per_sent_update"].get<double>(),
                    pr["packets_applied"].get<std::size_t>(),
                    pr["packets_received"].get<std::size_t>(), pr["duplicates_dropped"].get<std::size_t>(),
                    pr["rejected_bad_tag"].get<std::size_t>() + pr["rejected_malformed"].get<std::size_t>(),
                    pr["factors_unsent"].get<std::size_t>(), pr["mae_vs_joint"].get<double>(),
                    pr["ray_consistency_all_scans"].get<double>());
    std::printf("\njoint map ray consistency %.3f; packets applied %.2f %% of those offered; duplicate applications %zu; "
                "forged/corrupted sent %zu, rejected %zu, applied %zu; simulated %.0f s in %.0f s\n",
                j["ray_consistency_joint"].get<double>(), 100.0 * j["packets_applied_fraction"].get<double>(),
                j["duplicate_applications"].get<std::size_t>(), j["forged_or_corrupted_sent"].get<std::size_t>(),
                j["packets_rejected"].get<std::size_t>(), j["forged_applied"].get<std::size_t>(), j["simulated_s"].get<double>(),
                j["wall_s"].get<double>());
}

}  // namespace

int run_exchange_sim(const ExchangeSimOptions& o) {
    if (o.robots < 1 || o.robots > 64) throw crmap::ConfigError("exchange-sim: --robots must be in [1, 64]");
    if (!(o.rate_hz > 0.0)) throw crmap::ConfigError("exchange-sim: --rate-hz must be > 0");
    if (o.table) return run_table(o);
    scan_mode_of(o.mode);  // refuse a bad --mode before loading anything
    const auto t_start = Clock::now();
    const auto data = load_sim_data(o);
    if (o.mode == "scan" && !data->has_scan_packets())
        throw crmap::ConfigError("exchange-sim: --mode scan needs planar scans; " + o.data + " has 3-D keyframes (use voxel or auto)");
    const ex::TeamKey key = ex::team_key_from_passphrase("crmap exchange-sim");
    Team team;
    make_robots(team, *data, o, key);
    std::size_t forged_sent = 0;
    const double t = simulate(team, *data, o, forged_sent);
    const json j = sim_report(team, *data, o, t, forged_sent, t_start);
    if (o.json)
        std::printf("%s\n", j.dump().c_str());
    else
        print_sim_report(j, o);
    return 0;
}

}  // namespace crmap_cli
