// Fuzzes the map-delta decoders and a receiver (issue 6). The input is a packet body; it is fed as is
// (the tag check must reject it) and again with a valid team tag appended, so the parsers behind the
// MAC see every mutation: a team member's bug must not crash a teammate either. Accepted packets are
// applied to a small map.
#include <sodium.h>

#include <cstdint>
#include <vector>

#include "crmap/errors.h"
#include "crmap/exchange/delta.h"
#include "crmap/integrator.h"
#include "crmap/map.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
    namespace ex = crmap::exchange;
    static const ex::TeamKey key = ex::team_key_from_passphrase("fuzz team");
    constexpr std::size_t tag = 4;
    static crmap::Map map([] {
        crmap::MapOptions o;
        o.levels = 8;
        o.max_voxels = 1 << 16;
        return o;
    }());
    static crmap::Integrator integ(map);
    ex::ReceiverOptions ro;
    ro.own_origin = 0;
    for (std::uint16_t o = 1; o < 64; ++o) ro.team.push_back(o);
    ro.tag_bytes = tag;
    ex::DeltaReceiver rx(integ, ro, key);

    std::vector<std::uint8_t> tagged(data, data + size);
    unsigned char t[32];
    crypto_auth_hmacsha512256(t, tagged.data(), tagged.size(), key.data());
    tagged.insert(tagged.end(), t, t + tag);
    ex::DecodedPacket d;
    ex::decode_packet(data, size, key, tag, d);
    ex::decode_packet(tagged.data(), tagged.size(), key, tag, d);
    ex::PacketHeader h;
    ex::PlanarScan s;
    ex::decode_scan_packet(tagged.data(), tagged.size(), key, tag, h, s);
    rx.receive(data, size);
    rx.receive(tagged.data(), tagged.size());
    try {
        rx.apply();
    } catch (const crmap::CapacityError&) {
        // The map's voxel budget: a clear rejection, nothing applied.
    }
    return 0;
}
