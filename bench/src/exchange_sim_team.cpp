#include "exchange_sim_team.h"

#include <algorithm>
#include <random>

#include "crmap/errors.h"
#include "crmap/exchange/policy.h"

namespace crmap {
namespace bench {
namespace xsim {

namespace ex = exchange;

namespace {

// Robot r's map, integrator, sender, receiver and share of the scans.
void make_robot(Team& team, int r, const SimData& scans, const ExchangeSimOptions& o, const ex::TeamKey& key) {
    const int K = o.robots;
    std::vector<std::uint16_t> origins;
    for (int q = 0; q < K; ++q) origins.push_back(std::uint16_t(q + 1));
    Robot& R = team.robots[std::size_t(r)];
    R.map = std::make_unique<Map>(map_options(o.voxel_size_m));
    R.integ = std::make_unique<Integrator>(*R.map, cpu_backend());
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
    R.integ->set_factor_sink([&R](const AppliedFactor* f, std::size_t n) {
        R.updates += n;
        R.scan_factors.insert(R.scan_factors.end(), f, f + n);
    });
    const double voxel = R.map->voxel_size_m();
    R.receiver->set_scan_handler(ex::scan_integrator(
        *R.integ, [voxel](std::uint16_t, const ex::PlanarScan& ps) { return received_scan_rays(ps, voxel); }));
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

}  // namespace

ex::ScanMode scan_mode_of(const std::string& mode) {
    if (mode == "voxel") return ex::ScanMode::Voxel;
    if (mode == "scan") return ex::ScanMode::Scan;
    if (mode == "auto") return ex::ScanMode::Auto;
    throw ConfigError("exchange-sim: --mode must be voxel, scan or auto, got '" + mode + "'");
}

void make_robots(Team& team, const SimData& scans, const ExchangeSimOptions& o, const ex::TeamKey& key) {
    const int K = o.robots;
    team.robots = std::vector<Robot>(static_cast<std::size_t>(K));
    for (int r = 0; r < K; ++r) make_robot(team, r, scans, o, key);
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

SimulationRun simulate(Team& team, const SimData& scans, const ExchangeSimOptions& o) {
    const int K = o.robots;
    const ex::ScanPolicyOptions policy{scan_mode_of(o.mode)};
    Forger forger(o);
    SimulationRun run;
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
                run.forged_sent += forger.inject(team, r, pkt, t);
            }
        }
        for (int q = 0; q < K; ++q) deliver(team, q, t);
        if ((!busy && t > team.t_last_scan + o.max_delay_s + dt) || t > team.t_last_scan + o.drain_s) break;
    }
    for (int q = 0; q < K; ++q) deliver(team, q, 1e300);
    run.simulated_s = t;
    return run;
}

}  // namespace xsim
}  // namespace bench
}  // namespace crmap
