// Writes seed packet bodies (tags stripped) for fuzz_delta: a delta packet and a scan packet.
#include <cstdio>
#include <string>
#include <vector>

#include "crmap/exchange/delta.h"

int main(int argc, char** argv) {
    namespace ex = crmap::exchange;
    if (argc != 2) return 2;
    const ex::TeamKey key = ex::team_key_from_passphrase("fuzz team");
    ex::PacketHeader h;
    h.origin = 3;
    h.sequence = 17;
    h.resolution_tag = ex::resolution_tag(0.1);
    std::vector<ex::DeltaEntry> e;
    for (int n = 0; n < 40; ++n) e.push_back({{n % 7, n / 7, -n % 3}, std::uint32_t(100 + n % 9), std::uint32_t(1 + n % 4)});
    ex::PlanarScan s;
    s.angle_step_rad = 0.0174533;
    s.first_angle_rad = -1.5708;
    for (int n = 0; n < 60; ++n) s.ranges_m.push_back(2.0 + 0.01 * n);
    const std::vector<std::vector<std::uint8_t>> packets = {ex::encode_packet(h, e, key, 4), ex::encode_scan_packet(h, s, key, 4)};
    for (std::size_t k = 0; k < packets.size(); ++k) {
        const std::string path = std::string(argv[1]) + "/seed" + std::to_string(k);
        std::FILE* f = std::fopen(path.c_str(), "wb");
        if (!f) return 1;
        std::fwrite(packets[k].data(), 1, packets[k].size() - 4, f);
        std::fclose(f);
    }
    return 0;
}
