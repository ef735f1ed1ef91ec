#include "crmap/bench/exchange_sim.h"

#include <cmath>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <set>
#include <tuple>

#include "crmap/errors.h"
#include "crmap/exchange/codec.h"
#include "crmap/exchange/delta.h"
#include "exchange_sim_data.h"
#include "exchange_sim_team.h"

namespace crmap {
namespace bench {

namespace ex = exchange;
using json = nlohmann::json;

namespace {

using Clock = std::chrono::steady_clock;

// The key every robot of the simulated team shares.
ex::TeamKey team_key() { return ex::team_key_from_passphrase("crmap exchange-sim"); }

double mean_of(const std::vector<double>& v) {
    double s = 0.0;
    for (double x : v) s += x;
    return v.empty() ? 0.0 : s / double(v.size());
}

// Applied packets that no robot sent (origin outside the team, or a sequence beyond its origin's
// count): forgeries that got through.
std::size_t forged_applied(const xsim::Team& team) {
    const std::size_t K = team.robots.size();
    std::size_t n = 0;
    for (const xsim::Robot& Q : team.robots)
        for (const auto& id : Q.applied)
            if (id.first == 0 || id.first > K || id.second >= team.robots[std::size_t(id.first - 1)].sender->stats().packets_sent)
                ++n;
    return n;
}

// Robot r's counts and its map against the joint map.
ExchangeSimRobot robot_result(const xsim::Robot& R, int r, const xsim::SimData& scans, const eval::OccupancyView& joint_view,
                              std::size_t joint_voxels) {
    const auto view = eval::view_of(*R.map);
    const auto voxels = eval::common_known_voxels({view.get(), &joint_view});
    const auto e = eval::error_stats(*view, voxels, [&](const VoxelIndex& v) { return joint_view.at(v).mean; });
    const auto& ss = R.sender->stats();
    const auto& rs = R.receiver->stats();
    ExchangeSimRobot out;
    out.robot = r + 1;
    out.scans = R.end - R.first;
    out.voxel_updates = R.updates;
    out.bytes_sent = ss.bytes_sent, out.packets_sent = ss.packets_sent;
    out.bytes_per_voxel_update = double(ss.bytes_sent) / double(std::max<std::size_t>(1, R.updates));
    out.bytes_per_sent_update = double(ss.bytes_sent) / double(std::max<std::size_t>(1, ss.factors_sent));
    out.factors_sent = ss.factors_sent;
    out.factors_unsent = R.sender->pending_factors();
    out.packets_received = rs.packets;
    out.scans_sent_as_scans = R.scans_as_scan, out.scans_sent_as_voxels = R.scans_as_voxels;
    out.scan_modes = R.scan_modes;
    out.scans_applied = rs.scans_applied;
    out.packets_applied = rs.applied, out.duplicates_dropped = rs.duplicate, out.stale = rs.stale;
    out.rejected_bad_tag = rs.bad_tag, out.rejected_malformed = rs.malformed;
    out.duplicate_applications = R.duplicate_applications;
    out.mae_vs_joint = e.mae;
    out.voxels_compared = voxels.size();
    out.joint_voxels_known = double(voxels.size()) / double(std::max<std::size_t>(1, joint_voxels));
    out.ray_consistency_all_scans = scans.ray_consistency(*view);
    return out;
}

// The team totals and each robot's share, against the joint map of every scan.
ExchangeSimResult sim_result(const xsim::Team& team, const xsim::SimData& scans, const ExchangeSimOptions& o,
                             const xsim::SimulationRun& run) {
    Map joint(xsim::map_options(o.voxel_size_m));
    {
        Integrator ji(joint, xsim::cpu_backend());
        for (std::size_t k = 0; k < scans.size(); ++k) scans.integrate(ji, k);
    }
    const auto joint_view = eval::view_of(joint);
    ExchangeSimResult res;
    res.options = o;
    res.scans = scans.size();
    res.simulated_s = run.simulated_s;
    res.forged_or_corrupted_sent = run.forged_sent;
    res.forged_applied = forged_applied(team);
    std::vector<double> maes, rcs, coverage;
    for (std::size_t r = 0; r < team.robots.size(); ++r) {
        const xsim::Robot& R = team.robots[r];
        res.per_robot.push_back(robot_result(R, int(r), scans, *joint_view, joint.num_voxels()));
        const ExchangeSimRobot& pr = res.per_robot.back();
        const auto& rs = R.receiver->stats();
        maes.push_back(pr.mae_vs_joint);
        rcs.push_back(pr.ray_consistency_all_scans);
        coverage.push_back(pr.joint_voxels_known);
        res.bytes_sent += pr.bytes_sent, res.packets_sent += pr.packets_sent, res.packets_applied += pr.packets_applied;
        res.packets_rejected += rs.bad_tag + rs.malformed + rs.unknown_origin + rs.wrong_resolution;
        res.factors_sent += pr.factors_sent;
        res.duplicates_dropped += pr.duplicates_dropped, res.duplicate_applications += pr.duplicate_applications;
        res.voxel_updates += pr.voxel_updates;
        res.factors_unsent += pr.factors_unsent;
        res.scans_sent_as_scans += pr.scans_sent_as_scans;
    }
    // Packets the links offered: every packet sent, to each of the K − 1 teammates.
    const double offered = double(res.packets_sent) * double(std::max(0, o.robots - 1));
    res.bytes_per_voxel_update = double(res.bytes_sent) / double(std::max<std::size_t>(1, res.voxel_updates));
    res.bytes_per_sent_update = double(res.bytes_sent) / double(std::max<std::size_t>(1, res.factors_sent));
    res.packets_applied_fraction = offered > 0 ? double(res.packets_applied) / offered : 1.0;
    res.mae_vs_joint = mean_of(maes);
    res.ray_consistency_mean = mean_of(rcs);
    res.ray_consistency_joint = scans.ray_consistency(*joint_view);
    res.joint_voxels_known_mean = mean_of(coverage);
    return res;
}

// The bytes one scan's update takes in each format, added to the table's totals.
struct ScanSizes {
    double cell_list = 0.0, box = 0.0, voxel_56 = 0.0, scan = 0.0;
};

// The changed cells (voxels with a factor that is not L = 1: a CRM update) as a cell list and as
// their bounding box.
ScanSizes grid_sizes(const std::vector<AppliedFactor>& factors, const ex::FactorCodec& codec) {
    std::set<std::tuple<int, int, int>> changed;
    int i0 = 1 << 30, i1 = -(1 << 30), j0 = 1 << 30, j1 = -(1 << 30);
    for (const auto& f : factors) {
        if (codec.encode(f.factor) == codec.unit_code()) continue;
        changed.insert({f.voxel.i, f.voxel.j, f.voxel.k});
        i0 = std::min(i0, f.voxel.i), i1 = std::max(i1, f.voxel.i), j0 = std::min(j0, f.voxel.j), j1 = std::max(j1, f.voxel.j);
    }
    ScanSizes s;
    s.cell_list = 12.0 * double(changed.size());
    s.box = changed.empty() ? 16.0 : 4.0 * double(i1 - i0 + 1) * double(j1 - j0 + 1) + 16.0;
    return s;
}

// One scan's factors in crmap's voxel packets of `payload` bytes (0: one message).
double voxel_mode_bytes(const std::vector<AppliedFactor>& factors, std::size_t payload, const ExchangeSimOptions& o,
                        const ex::TeamKey& key) {
    ex::SenderOptions so;
    so.origin = 1;
    so.voxel_size_m = o.voxel_size_m;
    so.codec.code_bits = o.code_bits;
    so.tag_bytes = o.tag_bytes;
    so.payload_bytes = payload;
    ex::DeltaSender s(so, key);
    s.add(factors.data(), factors.size(), 0.0);
    s.poll(0.0);
    return double(s.stats().bytes_sent);
}

// One scan added to the table: its factors in every format, and its scan packet (sequence `seq`).
void add_scan(MessageSizeTable& t, const sensors::CarmenScan& sc, const std::vector<AppliedFactor>& factors, std::uint32_t seq,
              const ExchangeSimOptions& o, const ex::TeamKey& key, const ex::FactorCodec& codec) {
    const ScanSizes g = grid_sizes(factors, codec);
    t.cell_list += g.cell_list;
    t.bounding_box += g.box;
    t.best_grid += std::min(g.cell_list, g.box);
    t.pose_graph += 4.0 * double(sc.ranges_m.size()) + 12.0;
    t.voxel_updates += factors.size();
    const double voxel_56 = voxel_mode_bytes(factors, 56, o, key);
    t.voxel_mode_56 += voxel_56;
    t.voxel_mode_250 += voxel_mode_bytes(factors, 250, o, key);
    t.voxel_mode_1344 += voxel_mode_bytes(factors, 1344, o, key);
    t.voxel_mode_unbounded += voxel_mode_bytes(factors, 0, o, key);
    ex::PacketHeader h;
    h.origin = 1, h.sequence = seq, h.resolution_tag = ex::resolution_tag(o.voxel_size_m);
    const double scan_bytes = double(ex::encode_scan_packet(h, xsim::planar_scan_of(sc), key, o.tag_bytes).size());
    t.scan_mode += scan_bytes;
    t.scans_where_scan_mode_is_smaller_than_56B_voxel_mode += scan_bytes < voxel_56;
}

}  // namespace

void ExchangeSimOptions::validate() const {
    if (robots < 1 || robots > 64) throw ConfigError("exchange-sim: --robots must be in [1, 64]");
    // The simulation steps every 1/rate_hz s of simulated time, so the rate bounds its work per second.
    if (!(rate_hz >= 1e-3 && rate_hz <= 1e3))
        throw ConfigError("exchange-sim: --rate-hz must be in [0.001, 1000] (the simulation steps every 1/rate s)");
    if (every < 1) throw ConfigError("exchange-sim: --every must be >= 1 (1: every scan)");
    if (!(drain_s >= 0.0 && std::isfinite(drain_s))) throw ConfigError("exchange-sim: --drain must be finite and >= 0");
}

ExchangeSimResult run_exchange_sim(const ExchangeSimOptions& o) {
    o.validate();
    xsim::scan_mode_of(o.mode);  // refuse a bad mode before loading anything
    const auto t_start = Clock::now();
    const auto data = xsim::load_sim_data(o);
    if (o.mode == "scan" && !data->has_scan_packets())
        throw ConfigError("exchange-sim: --mode scan needs planar scans; " + o.data + " has 3-D keyframes (use voxel or auto)");
    xsim::Team team;
    xsim::make_robots(team, *data, o, team_key());
    const xsim::SimulationRun run = xsim::simulate(team, *data, o);
    ExchangeSimResult res = sim_result(team, *data, o, run);
    res.wall_s = std::chrono::duration<double>(Clock::now() - t_start).count();
    return res;
}

MessageSizeTable message_size_table(const ExchangeSimOptions& o) {
    o.validate();
    if (o.data == "hku")  // planar scans are what the table compares: its formats carry 2-D laser scans
        throw ConfigError("exchange-sim: the message-size table is made from a CARMEN log (intel, fr079 or a log's path), not hku");
    const auto scans = xsim::load_carmen_scans(o);
    Map map(xsim::map_options(o.voxel_size_m));
    Integrator integ(map);
    std::vector<AppliedFactor> factors;
    integ.set_factor_sink([&](const AppliedFactor* f, std::size_t n) { factors.insert(factors.end(), f, f + n); });
    const ex::TeamKey key = team_key();
    const ex::FactorCodec codec(ex::CodecOptions{o.code_bits, 8.0});
    MessageSizeTable t;
    t.log = o.data;
    t.scans = scans.size();
    t.voxel_size_m = o.voxel_size_m;
    t.code_bits = o.code_bits;
    t.tag_bytes = o.tag_bytes;
    std::uint32_t seq = 0;
    for (const auto& sc : scans) {
        factors.clear();
        xsim::integrate_carmen_scan(integ, sc);
        add_scan(t, sc, factors, seq++, o, key, codec);
    }
    return t;
}

json to_json(const ExchangeSimResult& res) {
    const ExchangeSimOptions& o = res.options;
    json per_robot = json::array();
    for (const ExchangeSimRobot& r : res.per_robot)
        per_robot.push_back({{"robot", r.robot}, {"scans", r.scans}, {"voxel_updates", r.voxel_updates},
                             {"bytes_sent", r.bytes_sent}, {"packets_sent", r.packets_sent},
                             {"bytes_per_voxel_update", r.bytes_per_voxel_update},
                             {"bytes_per_sent_update", r.bytes_per_sent_update}, {"factors_sent", r.factors_sent},
                             {"factors_unsent", r.factors_unsent}, {"packets_received", r.packets_received},
                             {"scans_sent_as_scans", r.scans_sent_as_scans}, {"scans_sent_as_voxels", r.scans_sent_as_voxels},
                             {"scan_modes", r.scan_modes}, {"scans_applied", r.scans_applied},
                             {"packets_applied", r.packets_applied}, {"duplicates_dropped", r.duplicates_dropped},
                             {"stale", r.stale}, {"rejected_bad_tag", r.rejected_bad_tag},
                             {"rejected_malformed", r.rejected_malformed}, {"duplicate_applications", r.duplicate_applications},
                             {"mae_vs_joint", r.mae_vs_joint}, {"voxels_compared", r.voxels_compared},
                             {"joint_voxels_known", r.joint_voxels_known}, {"ray_consistency_all_scans", r.ray_consistency_all_scans}});
    return {{"log", o.data}, {"scans", res.scans}, {"robots", o.robots}, {"payload_bytes", o.payload_bytes},
            {"rate_hz", o.rate_hz}, {"loss", o.loss}, {"repeats", o.repeats}, {"duplicate", o.duplicate},
            {"max_delay_s", o.max_delay_s}, {"code_bits", o.code_bits}, {"tag_bytes", o.tag_bytes},
            {"voxel_size_m", o.voxel_size_m}, {"simulated_s", res.simulated_s},
            {"bytes_per_voxel_update", res.bytes_per_voxel_update}, {"bytes_per_sent_update", res.bytes_per_sent_update},
            {"voxel_updates", res.voxel_updates}, {"factors_sent", res.factors_sent}, {"bytes_sent", res.bytes_sent},
            {"packets_sent", res.packets_sent}, {"packets_applied", res.packets_applied},
            {"packets_applied_fraction", res.packets_applied_fraction}, {"packets_rejected", res.packets_rejected},
            {"forged_or_corrupted_sent", res.forged_or_corrupted_sent}, {"forged_applied", res.forged_applied},
            {"duplicates_dropped", res.duplicates_dropped}, {"duplicate_applications", res.duplicate_applications},
            {"factors_unsent", res.factors_unsent}, {"mode", o.mode}, {"scans_sent_as_scans", res.scans_sent_as_scans},
            {"mae_vs_joint", res.mae_vs_joint}, {"ray_consistency_mean", res.ray_consistency_mean},
            {"ray_consistency_joint", res.ray_consistency_joint}, {"joint_voxels_known_mean", res.joint_voxels_known_mean},
            {"wall_s", res.wall_s}, {"per_robot", per_robot}};
}

json to_json(const MessageSizeTable& t) {
    // The byte totals and the voxel updates are written as numbers with a fraction, as the table has
    // always written them.
    return {{"log", t.log}, {"scans", t.scans}, {"voxel_size_m", t.voxel_size_m}, {"code_bits", t.code_bits},
            {"tag_bytes", t.tag_bytes}, {"voxel_updates", double(t.voxel_updates)},
            {"bytes_total", {{"cell_list", t.cell_list}, {"bounding_box", t.bounding_box}, {"best_grid", t.best_grid},
                             {"pose_graph", t.pose_graph}, {"scan_mode", t.scan_mode}, {"voxel_mode_56", t.voxel_mode_56},
                             {"voxel_mode_250", t.voxel_mode_250}, {"voxel_mode_1344", t.voxel_mode_1344},
                             {"voxel_mode_unbounded", t.voxel_mode_unbounded}}},
            {"scans_where_scan_mode_is_smaller_than_56B_voxel_mode", t.scans_where_scan_mode_is_smaller_than_56B_voxel_mode}};
}

}  // namespace bench
}  // namespace crmap
