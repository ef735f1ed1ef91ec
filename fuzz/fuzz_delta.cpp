// Fuzzes the map-delta decoders, a receiver and the receiver-state reader. The input is a packet body;
// it is fed as is (the tag check must reject it) and again with a valid team tag appended, so the
// parsers behind the MAC see every mutation: a team member's bug must not crash a teammate either.
// Accepted packets are applied to a small map. The same input, as is and with a valid BLAKE2b check
// appended, is also offered to DeltaReceiver::restore_state (a state file someone damaged or wrote),
// which must refuse it with FormatError or ConfigError or take it whole.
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
    ro.window = 64;  // small, so that state bodies of several origins fit a short input
    ro.apply_chunk_factors = 4096;
    ex::DeltaReceiver rx(integ, ro, key);

    // Receiver state: as is, then with a valid check (the parser behind the check).
    std::vector<std::uint8_t> checked(data, data + size);
    unsigned char c[32];
    crypto_generichash(c, sizeof c, checked.data(), checked.size(), nullptr, 0);
    checked.insert(checked.end(), c, c + sizeof c);
    auto restore = [&](const std::uint8_t* bytes, std::size_t n) {
        try {
            rx.restore_state(bytes, n);
        } catch (const crmap::FormatError&) {
            // refused whole: the receiver is unchanged
        } catch (const crmap::ConfigError&) {
            // another window
        }
    };
    restore(data, size);
    restore(checked.data(), checked.size());
    (void)rx.save_state();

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
    (void)rx.save_state();
    try {
        rx.apply();
    } catch (const crmap::CapacityError&) {
        // The map's voxel budget: a clear rejection, nothing applied.
    }
    return 0;
}
