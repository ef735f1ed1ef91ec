// Writes seed bodies (tags and checks stripped) for fuzz_delta: a delta packet and a scan packet of the
// current version, and a receiver state (window 64, as the fuzz target's receiver) of two origins, one
// of which restarted once.
#include <cstdio>
#include <string>
#include <vector>

#include "crmap/exchange/delta.h"
#include "crmap/integrator.h"
#include "crmap/map.h"

int main(int argc, char** argv) {
    namespace ex = crmap::exchange;
    if (argc != 2) return 2;
    const ex::TeamKey key = ex::team_key_from_passphrase("fuzz team");
    ex::PacketHeader h;
    h.origin = 3;
    h.session = 0x5eed;
    h.sequence = 17;
    h.resolution_tag = ex::resolution_tag(0.1);
    std::vector<ex::DeltaEntry> e;
    for (int n = 0; n < 40; ++n) e.push_back({{n % 7, n / 7, -n % 3}, std::uint32_t(100 + n % 9), std::uint32_t(1 + n % 4)});
    ex::PlanarScan s;
    s.angle_step_rad = 0.0174533;
    s.first_angle_rad = -1.5708;
    for (int n = 0; n < 60; ++n) s.ranges_m.push_back(2.0 + 0.01 * n);
    const auto delta = ex::encode_packet(h, e, key, 4);
    const auto scan = ex::encode_scan_packet(h, s, key, 4);

    crmap::MapOptions mo;
    mo.levels = 8;
    crmap::Map map(mo);
    crmap::Integrator integ(map);
    ex::ReceiverOptions ro;
    ro.team = {1, 3};
    ro.tag_bytes = 4;
    ro.window = 64;
    ex::DeltaReceiver rx(integ, ro, key);
    for (std::uint32_t session : {7u, 8u})
        for (std::uint32_t q = 0; q < 5; ++q) {
            ex::PacketHeader g = h;
            g.origin = 1, g.session = session, g.sequence = 3 * q;
            const auto p = ex::encode_packet(g, e, key, 4);
            rx.receive(p.data(), p.size());
        }
    rx.receive(delta.data(), delta.size());
    rx.apply();
    const auto state = rx.save_state();

    const std::vector<std::pair<std::vector<std::uint8_t>, std::size_t>> seeds = {{delta, 4}, {scan, 4}, {state, 32}};
    for (std::size_t k = 0; k < seeds.size(); ++k) {
        const std::string path = std::string(argv[1]) + "/seed" + std::to_string(k);
        std::FILE* f = std::fopen(path.c_str(), "wb");
        if (!f) return 1;
        std::fwrite(seeds[k].first.data(), 1, seeds[k].first.size() - seeds[k].second, f);
        std::fclose(f);
    }
    return 0;
}
