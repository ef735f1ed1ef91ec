// Map deltas: factor codes against their definition, packets (round trip, every corruption
// rejected, malformed bodies under a valid tag rejected without a crash), recorded factors replayed
// through apply_factors equal the integration bit for bit (every backend and storage), exactly-once
// delivery under duplication and reordering, fidelity of quantised factors against exact double
// products, and the lossy channel's statistics.
#include <gtest/gtest.h>
#include <sodium.h>

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <functional>
#include <map>
#include <random>
#include <set>
#include <string>
#include <thread>
#include <tuple>
#include <type_traits>
#include <vector>

#include <nlohmann/json.hpp>

#include "crmap/errors.h"
#include "crmap/exchange/channel.h"
#include "crmap/exchange/dds.h"
#include "crmap/exchange/delta.h"
#include "crmap/exchange/relay.h"
#include "crmap/exchange/udp.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::AppliedFactor;
using crmap::Backend;
using crmap::BeliefStorage;
using crmap::Integrator;
using crmap::Map;
using crmap::VoxelIndex;
namespace ex = crmap::exchange;

const ex::TeamKey kKey = ex::team_key_from_passphrase("crmap test team");

// Factors as K1 makes them: simulated sweeps of the furnished room, recorded from the integrator, one
// vector per batch (per call of the sink).
std::vector<std::vector<AppliedFactor>> recorded_batches(Map& map, Backend backend, int sweeps) {
    const auto scene = crmap::sensors::Scene::furnished_room();
    crmap::sensors::SimulatedLidar lidar;
    lidar.rays_azimuth = 180;
    crmap::IntegratorOptions o;
    o.backend = backend;
    Integrator integ(map, o);
    std::vector<std::vector<AppliedFactor>> out;
    integ.set_factor_sink([&](const AppliedFactor* f, std::size_t n) { out.emplace_back(f, f + n); });
    for (int k = 0; k < sweeps; ++k) {
        const crmap::Vec3 origin{-1.0 + 0.5 * k, -0.5 + 0.2 * k, 1.2};
        const auto pts = lidar.scan(scene, origin, std::uint64_t(k));
        crmap::sensors::integrate_points(integ, crmap::PointSpan(pts.data(), pts.size() / 3), origin,
                                         crmap::sensors::LidarModel{});
    }
    return out;
}

std::vector<AppliedFactor> recorded_factors(Map& map, Backend backend, int sweeps) {
    std::vector<AppliedFactor> all;
    for (const auto& b : recorded_batches(map, backend, sweeps)) all.insert(all.end(), b.begin(), b.end());
    return all;
}

crmap::MapOptions map_options(BeliefStorage storage = BeliefStorage::Float32) {
    crmap::MapOptions mo;
    mo.prior_mean = 0.1;
    mo.storage = storage;
    return mo;
}

ex::ReceiverOptions team_receiver() {
    ex::ReceiverOptions ro;
    ro.own_origin = 2;
    ro.team = {1, 2, 3};
    return ro;
}

TEST(FactorCodec, ExactCodesAndNearestLogRatio) {
    for (int bits : {4, 6, 8, 12}) {
        const ex::FactorCodec c(ex::CodecOptions{bits, 8.0});
        EXPECT_EQ(c.encode({-1.0f, 1.0f}), 0u);  // 1 − m: L = 0
        EXPECT_EQ(c.encode({1.0f, 0.0f}), c.infinite_code());  // m: L = ∞
        EXPECT_EQ(c.encode({0.0f, 1.0f}), c.unit_code());  // constant: L = 1
        EXPECT_EQ(c.decode(0).a, -1.0f);
        EXPECT_EQ(c.decode(0).b, 1.0f);
        EXPECT_EQ(c.decode(c.infinite_code()).b, 0.0f);
        EXPECT_EQ(c.log_ratio(c.unit_code()), 0.0);
        std::mt19937 rng{unsigned(bits)};
        std::uniform_real_distribution<double> u(-8.0, 8.0);
        for (int n = 0; n < 2000; ++n) {
            const double log_l = u(rng);
            const double l = std::exp(log_l);
            const crm_factor f = l >= 1.0 ? crm_factor{float(1.0 - 1.0 / l), float(1.0 / l)} : crm_factor{float(l - 1.0), 1.0f};
            const std::uint32_t code = c.encode(f);
            ASSERT_GT(code, 0u);
            ASSERT_LT(code, c.infinite_code());
            // Nearest on the grid: within half a step, plus the float rounding of a factor: a ± 2^-24 at
            // L < 1 moves log L by 2^-24 / L, b's relative 2^-24 moves it by 2^-24 at L ≥ 1.
            const double rounding = 1e-6 + 6e-8 * std::exp(std::max(0.0, -log_l));
            EXPECT_LE(std::fabs(c.log_ratio(code) - log_l), c.step() / 2 + rounding) << bits;
            const crm_factor back = c.decode(code);
            EXPECT_NEAR(std::log((double(back.a) + back.b) / back.b), c.log_ratio(code),
                        1e-6 + 6e-8 * std::exp(std::max(0.0, -c.log_ratio(code))));
            EXPECT_FLOAT_EQ(std::max(back.a + back.b, back.b), 1.0f);  // K1's scale
        }
        // Finite ratios beyond the grid clamp to its ends, never to the exact codes.
        EXPECT_EQ(c.encode({1.0f, 1e-30f}), c.infinite_code() - 1);
        EXPECT_EQ(c.encode({-1.0f + 1e-7f, 1.0f}), 1u);
        EXPECT_THROW(c.encode({0.5f, -0.1f}), crmap::ConfigError);
        EXPECT_THROW(c.encode({-2.0f, 1.0f}), crmap::ConfigError);
        EXPECT_THROW(c.log_ratio(c.num_codes()), crmap::FormatError);
    }
    EXPECT_THROW(ex::FactorCodec(ex::CodecOptions{3, 8.0}), crmap::ConfigError);
    EXPECT_THROW(ex::FactorCodec(ex::CodecOptions{8, 0.3}), crmap::ConfigError);
}

ex::PacketHeader header(std::uint16_t origin, std::uint32_t seq, int bits = 8) {
    ex::PacketHeader h;
    h.origin = origin;
    h.sequence = seq;
    h.resolution_tag = ex::resolution_tag(0.1);
    h.codec.code_bits = bits;
    return h;
}

std::vector<ex::DeltaEntry> random_entries(std::mt19937& rng, std::size_t n, int bits) {
    std::uniform_int_distribution<int> near(-40, 40), code(0, (1 << bits) - 1), far(-ex::kMaxDeltaIndex, ex::kMaxDeltaIndex);
    std::vector<ex::DeltaEntry> e;
    for (std::size_t k = 0; k < n; ++k) {
        VoxelIndex v = k % 7 == 3 ? VoxelIndex{far(rng), far(rng), far(rng)} : VoxelIndex{near(rng), near(rng), near(rng)};
        e.push_back({v, std::uint32_t(code(rng)), k % 11 == 0 ? 6000u : 1u + std::uint32_t(k % 3)});
        if (k % 5 == 0) e.push_back(e.back());  // the same voxel and factor again (merged)
    }
    // Two bins that merged would exceed 65535 stay two entries.
    e.push_back({{7, 7, 7}, 2, 40000});
    e.push_back({{7, 7, 7}, 2, 40000});
    e.push_back({{ex::kMaxDeltaIndex, -ex::kMaxDeltaIndex, 0}, 1});
    return e;
}

// Equal as multisets of single factors (entries carry counts; the encoder merges equal ones).
bool same_multiset(const std::vector<ex::DeltaEntry>& a, const std::vector<ex::DeltaEntry>& b) {
    auto expand = [](const std::vector<ex::DeltaEntry>& v) {
        std::map<std::tuple<int, int, int, std::uint32_t>, std::uint64_t> m;
        for (const auto& e : v) m[{e.voxel.i, e.voxel.j, e.voxel.k, e.code}] += e.count;
        return m;
    };
    return expand(a) == expand(b);
}

TEST(DeltaPacket, RoundTripsEveryFieldAndEntry) {
    std::mt19937 rng(3);
    for (int bits : {4, 6, 8, 12})
        for (std::size_t tag : {4u, 8u, 32u}) {
            const auto entries = random_entries(rng, 300, bits);
            const auto bytes = ex::encode_packet(header(7, 123456789u, bits), entries, kKey, tag);
            ex::DecodedPacket p;
            ASSERT_EQ(ex::decode_packet(bytes.data(), bytes.size(), kKey, tag, p), ex::PacketStatus::Applied);
            EXPECT_EQ(p.header.origin, 7);
            EXPECT_EQ(p.header.sequence, 123456789u);
            EXPECT_EQ(p.header.resolution_tag, 1000);
            EXPECT_EQ(p.header.codec.code_bits, bits);
            EXPECT_EQ(p.header.codec.max_abs_log_ratio, 8.0);
            EXPECT_TRUE(same_multiset(p.entries, entries));
        }
    EXPECT_THROW(ex::encode_packet(header(1, 1), {}, kKey, 8), crmap::ConfigError);
    EXPECT_THROW(ex::encode_packet(header(1, 1), {{{1 << 20, 0, 0}, 3}}, kKey, 8), crmap::ConfigError);
    EXPECT_THROW(ex::encode_packet(header(1, 1, 6), {{{0, 0, 0}, 64}}, kKey, 8), crmap::ConfigError);
    EXPECT_THROW(ex::encode_packet(header(1, 1), {{{0, 0, 0}, 3}}, kKey, 3), crmap::ConfigError);
    EXPECT_THROW(ex::encode_packet(header(1, 1), {{{0, 0, 0}, 3, 0}}, kKey, 8), crmap::ConfigError);
    // At most 2^20 factors a packet, so no packet expands into more than a receiver can hold.
    std::vector<ex::DeltaEntry> heavy;
    for (int n = 0; n < 17; ++n) heavy.push_back({{n, 0, 0}, 3, 65535});
    EXPECT_THROW(ex::encode_packet(header(1, 1), heavy, kKey, 8), crmap::ConfigError);
    heavy.pop_back();
    ex::DecodedPacket hp;
    const auto ok = ex::encode_packet(header(1, 1), heavy, kKey, 8);
    EXPECT_EQ(ex::decode_packet(ok.data(), ok.size(), kKey, 8, hp), ex::PacketStatus::Applied);
}

// Packets key only the axes their entries vary along: planar, linear and single-voxel packets (at
// either end of the delta range) round-trip, and a planar packet is smaller than the same entries
// spread over two planes.
TEST(DeltaPacket, ConstantAxesRoundTripAndShrinkThePacket) {
    std::mt19937 rng(11);
    const int far = (1 << 20) - 1;
    for (unsigned axes = 0; axes < 8; ++axes)
        for (const int base : {0, -far, far - 300}) {
            std::vector<ex::DeltaEntry> entries;
            for (int n = 0; n < 200; ++n) {
                auto pick = [&](unsigned bit) { return (axes & bit) ? base + int(rng() % 300) : base; };
                entries.push_back({{pick(1), pick(2), pick(4)}, std::uint32_t(rng() % 64), 1 + std::uint32_t(rng() % 3)});
            }
            const auto bytes = ex::encode_packet(header(3, 4, 6), entries, kKey, 4);
            ex::DecodedPacket p;
            ASSERT_EQ(ex::decode_packet(bytes.data(), bytes.size(), kKey, 4, p), ex::PacketStatus::Applied) << axes << " " << base;
            EXPECT_TRUE(same_multiset(p.entries, entries)) << "axes " << axes << ", base " << base;
        }
    std::vector<ex::DeltaEntry> plane, two_planes;
    for (int i = 0; i < 12; ++i)
        for (int j = 0; j < 12; ++j) {
            plane.push_back({{i, j, 0}, 5, 1});
            two_planes.push_back({{i, j, (i + j) % 2}, 5, 1});
        }
    EXPECT_LT(ex::encode_packet(header(3, 4, 6), plane, kKey, 4).size(), ex::encode_packet(header(3, 4, 6), two_planes, kKey, 4).size());
}

TEST(DeltaPacket, EveryBitFlipTruncationAndForeignKeyIsRejected) {
    std::mt19937 rng(5);
    const auto bytes = ex::encode_packet(header(2, 9), random_entries(rng, 40, 6), kKey, 4);
    ex::DecodedPacket p;
    for (std::size_t bit = 0; bit < 8 * bytes.size(); ++bit) {
        auto bad = bytes;
        bad[bit / 8] = std::uint8_t(bad[bit / 8] ^ (1u << (bit % 8)));
        ASSERT_EQ(ex::decode_packet(bad.data(), bad.size(), kKey, 4, p), ex::PacketStatus::BadTag) << bit;
    }
    for (std::size_t n = 0; n < bytes.size(); ++n)
        ASSERT_EQ(ex::decode_packet(bytes.data(), n, kKey, 4, p), ex::PacketStatus::BadTag) << n;
    EXPECT_EQ(ex::decode_packet(bytes.data(), bytes.size(), ex::team_key_from_passphrase("other team"), 4, p),
              ex::PacketStatus::BadTag);
    EXPECT_EQ(ex::decode_packet(nullptr, 0, kKey, 4, p), ex::PacketStatus::BadTag);
}

TEST(ScanPacket, RoundTripsToItsQuantisationAndRejectsCorruption) {
    ex::PlanarScan s;
    s.x_m = 12.3456, s.y_m = -7.891, s.theta_rad = -2.5, s.first_angle_rad = -M_PI / 2, s.angle_step_rad = M_PI / 180;
    std::mt19937 rng(2);
    std::uniform_real_distribution<double> r(0.1, 80.0);
    for (int n = 0; n < 181; ++n) s.ranges_m.push_back(n % 9 == 0 ? 81.83 : r(rng));
    const auto bytes = ex::encode_scan_packet(header(4, 77), s, kKey, 8);
    EXPECT_TRUE(ex::is_scan_packet(bytes.data(), bytes.size()));
    ex::PacketHeader h;
    ex::PlanarScan back;
    ASSERT_EQ(ex::decode_scan_packet(bytes.data(), bytes.size(), kKey, 8, h, back), ex::PacketStatus::Applied);
    EXPECT_EQ(h.origin, 4);
    EXPECT_EQ(h.sequence, 77u);
    EXPECT_NEAR(back.x_m, s.x_m, 5e-4);  // 1 mm grid
    EXPECT_NEAR(back.y_m, s.y_m, 5e-4);
    EXPECT_NEAR(std::remainder(back.theta_rad - s.theta_rad, 2 * M_PI), 0.0, M_PI / 65536);
    EXPECT_NEAR(back.angle_step_rad, s.angle_step_rad, 5e-6);
    ASSERT_EQ(back.ranges_m.size(), s.ranges_m.size());
    for (std::size_t n = 0; n < s.ranges_m.size(); ++n) EXPECT_NEAR(back.ranges_m[n], s.ranges_m[n], 0.005 + 1e-9);
    ex::DecodedPacket d;  // a scan packet is not a delta packet, and the reverse
    EXPECT_EQ(ex::decode_packet(bytes.data(), bytes.size(), kKey, 8, d), ex::PacketStatus::Malformed);
    const auto delta = ex::encode_packet(header(4, 78), {{{1, 2, 3}, 5}}, kKey, 8);
    EXPECT_EQ(ex::decode_scan_packet(delta.data(), delta.size(), kKey, 8, h, back), ex::PacketStatus::Malformed);
    for (std::size_t bit = 0; bit < 8 * bytes.size(); bit += 7) {
        auto bad = bytes;
        bad[bit / 8] = std::uint8_t(bad[bit / 8] ^ (1u << (bit % 8)));
        ASSERT_EQ(ex::decode_scan_packet(bad.data(), bad.size(), kKey, 8, h, back), ex::PacketStatus::BadTag);
    }
    s.ranges_m[3] = -1.0;
    EXPECT_THROW(ex::encode_scan_packet(header(4, 79), s, kKey, 8), crmap::ConfigError);
}

// fuzz_delta's finding: a scan body whose range step overflowed int64 (undefined behaviour) must be
// Malformed. (The body as found, in today's header: version 3 and a session after the origin.)
TEST(ScanPacket, HugeRangeStepIsMalformed) {
    std::vector<std::uint8_t> body = {ex::kPacketVersion, 0x10, 0x03, 0x00, 0x2a, 0x00, 0x00, 0x00, 0x11, 0x00, 0x00, 0x00, 0xe8, 0x03, 0x00, 0x00, 0x00, 0x69, 0x6e, 0x74, 0x38, 0xf5, 0x01, 0xd1, 0xf1, 0x12, 0x72, 0x1f, 0xca, 0xdb, 0x6d, 0xb6, 0xdb, 0x6d, 0xb6, 0xdb, 0x6d, 0xb6, 0xdb, 0x9d, 0xb6, 0xdb, 0x6d, 0xb6, 0x2c, 0x1b, 0x46, 0x63, 0x13, 0x72, 0xa2, 0x31, 0x6d, 0x2c, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xdb, 0x6d, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xdb, 0x6d, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x00, 0xd8};
    const ex::TeamKey key = ex::team_key_from_passphrase("fuzz team");
    unsigned char t[32];
    crypto_auth_hmacsha512256(t, body.data(), body.size(), key.data());
    body.insert(body.end(), t, t + 4);
    ex::PacketHeader h;
    ex::PlanarScan s;
    EXPECT_EQ(ex::decode_scan_packet(body.data(), body.size(), key, 4, h, s), ex::PacketStatus::Malformed);
}

// A body re-tagged with the team key (a buggy or malicious team member): every mutation either decodes
// to a valid packet, is Malformed, or (cut below the smallest packet) fails as too short; none crashes
// (the fuzz target explores this further).
TEST(DeltaPacket, MalformedBodiesUnderAValidTagAreRejected) {
    std::mt19937 rng(11);
    const std::size_t tag = 8;
    auto retag = [&](std::vector<std::uint8_t> body) {
        unsigned char t[32];
        crypto_auth_hmacsha512256(t, body.data(), body.size(), kKey.data());
        body.insert(body.end(), t, t + tag);
        return body;
    };
    const auto good = ex::encode_packet(header(3, 1), random_entries(rng, 60, 8), kKey, tag);
    const std::vector<std::uint8_t> body(good.begin(), good.end() - long(tag));
    std::uniform_int_distribution<int> byte(0, 255);
    std::size_t malformed = 0;
    for (int n = 0; n < 20000; ++n) {
        auto b = body;
        const int edits = 1 + n % 4;
        for (int e = 0; e < edits; ++e) b[std::size_t(rng() % b.size())] = std::uint8_t(byte(rng));
        if (n % 3 == 0) b.resize(std::size_t(rng() % b.size()) + 1);
        const auto pkt = retag(b);
        ex::DecodedPacket p;
        const auto s = ex::decode_packet(pkt.data(), pkt.size(), kKey, tag, p);
        // Any body of at least one byte passes the tag; a mutated version byte is WrongVersion.
        ASSERT_TRUE(s == ex::PacketStatus::Applied || s == ex::PacketStatus::Malformed ||
                    (s == ex::PacketStatus::WrongVersion && b[0] != ex::kPacketVersion));
        malformed += s == ex::PacketStatus::Malformed;
        if (s == ex::PacketStatus::Applied) {
            for (const auto& e : p.entries) {
                ASSERT_LT(e.code, 1u << p.header.codec.code_bits);
                ASSERT_LE(std::abs(e.voxel.i), ex::kMaxDeltaIndex);
            }
        }
    }
    EXPECT_GT(malformed, 10000u);
    // A trailing byte after the stream is malformed too.
    auto extra = body;
    extra.push_back(0);
    const auto pkt = retag(extra);
    ex::DecodedPacket p;
    EXPECT_EQ(ex::decode_packet(pkt.data(), pkt.size(), kKey, tag, p), ex::PacketStatus::Malformed);
}

// The recorded factors are the integration's own: replayed batch by batch through apply_factors onto
// the map as it was, they give the integrated map bit for bit (same K2, same factors in the same order
// per voxel), in every storage mode and for every backend (opencl reads them back from the device).
TEST(FactorSink, ReplayingRecordedFactorsReproducesTheIntegrationBitForBit) {
    for (BeliefStorage st : {BeliefStorage::Float32, BeliefStorage::Float16, BeliefStorage::Log8})
        for (Backend be : {Backend::Sequential, Backend::Cpu, Backend::OpenCL}) {
            Map a(map_options(st));
            std::vector<std::vector<AppliedFactor>> batches;
            try {
                batches = recorded_batches(a, be, be == Backend::Sequential ? 1 : 2);
            } catch (const crmap::BackendError&) {
                continue;  // no OpenCL device here (make test installs PoCL)
            }
            ASSERT_GT(batches.size(), 1u);
            Map b(map_options(st));
            Integrator integ(b);
            bool called = false;
            integ.set_factor_sink([&](const AppliedFactor*, std::size_t) { called = true; });
            for (const auto& f : batches) integ.apply_factors(f.data(), f.size());
            EXPECT_FALSE(called);  // received evidence is never reported as one's own
            EXPECT_TRUE(crmap_test::snapshot(b) == crmap_test::snapshot(a)) << crmap::to_string(st) << " " << crmap::to_string(be);
        }
}

TEST(FactorSink, ApplyFactorsRejectsBadInputAndChangesNothing) {
    Map m(map_options());
    Integrator integ(m);
    const AppliedFactor good{{1, 2, 3}, {0.5f, 0.5f}};
    integ.apply_factors(&good, 1);
    const auto before = crmap_test::snapshot(m);
    for (crm_factor bad : {crm_factor{0.5f, -0.5f}, crm_factor{-2.0f, 1.0f}, crm_factor{0.0f, 0.0f},
                           crm_factor{NAN, 1.0f}, crm_factor{INFINITY, 1.0f}}) {
        const AppliedFactor fs[2] = {{{4, 5, 6}, {0.5f, 0.5f}}, {{7, 8, 9}, bad}};
        EXPECT_THROW(integ.apply_factors(fs, 2), crmap::ConfigError);
    }
    const AppliedFactor far{{1 << 30, 0, 0}, {0.5f, 0.5f}};
    EXPECT_THROW(integ.apply_factors(&far, 1), crmap::ConfigError);
    EXPECT_TRUE(crmap_test::snapshot(m) == before);
    crmap::MapOptions small = map_options();
    small.max_voxels = 1;
    Map s(small);
    Integrator is(s);
    const AppliedFactor two[2] = {{{0, 0, 0}, {0.5f, 0.5f}}, {{0, 0, 1}, {0.5f, 0.5f}}};
    EXPECT_THROW(is.apply_factors(two, 2), crmap::CapacityError);
    EXPECT_EQ(s.num_voxels(), 0u);
    // Through a receiver: packets whose evidence the map refused are not counted as applied.
    ex::SenderOptions so;
    so.origin = 1;
    ex::DeltaSender sender(so, kKey);
    sender.add(two, 2, 0.0);
    ex::DeltaReceiver rx(is, team_receiver(), kKey);
    for (const auto& p : sender.poll(0.0)) ASSERT_EQ(rx.receive(p.data(), p.size()), ex::PacketStatus::Applied);
    EXPECT_THROW(rx.apply(), crmap::CapacityError);
    EXPECT_EQ(rx.stats().applied, 0u);
    EXPECT_TRUE(rx.last_applied().empty());
    EXPECT_EQ(s.num_voxels(), 0u);
}

struct Robots {
    Map a{map_options()};
    std::vector<AppliedFactor> factors;
    std::vector<std::vector<std::uint8_t>> packets;
};

Robots sent_packets(std::size_t payload, int bits) {
    Robots r;
    r.factors = recorded_factors(r.a, Backend::Cpu, 2);
    ex::SenderOptions so;
    so.origin = 1;
    so.payload_bytes = payload;
    so.codec.code_bits = bits;
    ex::DeltaSender sender(so, kKey);
    sender.add(r.factors.data(), r.factors.size(), 0.0);
    r.packets = sender.poll(0.0);
    EXPECT_EQ(sender.pending_factors(), 0u);
    return r;
}

TEST(DeltaExchange, DuplicatesAndReorderingLeaveTheMapBitIdentical) {
    const Robots r = sent_packets(250, 8);
    ASSERT_GT(r.packets.size(), 20u);
    for (const auto& p : r.packets) EXPECT_LE(p.size(), 250u);
    // In order, each packet once.
    Map once(map_options());
    Integrator io(once);
    ex::DeltaReceiver ro(io, team_receiver(), kKey);
    for (const auto& p : r.packets) ASSERT_EQ(ro.receive(p.data(), p.size()), ex::PacketStatus::Applied);
    ro.apply();
    // Every packet up to 16 times, shuffled.
    std::mt19937 rng(17);
    std::vector<const std::vector<std::uint8_t>*> copies;
    for (const auto& p : r.packets)
        for (unsigned c = 0; c < 1 + rng() % 16; ++c) copies.push_back(&p);
    std::shuffle(copies.begin(), copies.end(), rng);
    Map many(map_options());
    Integrator im(many);
    ex::DeltaReceiver rm(im, team_receiver(), kKey);
    for (const auto* p : copies) rm.receive(p->data(), p->size());
    rm.apply();
    EXPECT_EQ(rm.stats().applied, r.packets.size());
    EXPECT_EQ(rm.stats().duplicate, copies.size() - r.packets.size());
    EXPECT_TRUE(crmap_test::snapshot(many) == crmap_test::snapshot(once));
    // Applied as they arrive (one apply per packet, shuffled): never twice, and the same map to float
    // rounding (the products are taken in another order).
    Map eager(map_options());
    Integrator ie(eager);
    ex::DeltaReceiver re(ie, team_receiver(), kKey);
    std::set<std::pair<int, std::uint32_t>> applied;
    for (const auto* p : copies) {
        re.receive(p->data(), p->size());
        re.apply();
        for (const auto& id : re.last_applied()) EXPECT_TRUE(applied.insert({id.origin, id.sequence}).second);
    }
    EXPECT_EQ(applied.size(), r.packets.size());
    const auto se = crmap_test::snapshot(eager), so = crmap_test::snapshot(once);
    ASSERT_EQ(se.index, so.index);
    // Float32 products in another order, renormalised after every packet instead of once: rounding
    // (1e-5 in the mean), which renormalisation amplifies in a few voxels (2 of 120,363 on this stream,
    // by up to 2.3e-4).
    double max_d = 0.0;
    std::size_t beyond_rounding = 0;
    for (std::size_t k = 0; k < se.mean.size(); ++k) {
        const double d = std::fabs(double(se.mean[k]) - so.mean[k]);
        max_d = std::max(max_d, d);
        beyond_rounding += d > 1e-5 ? 1 : 0;
    }
    EXPECT_LE(beyond_rounding, se.mean.size() / 10000);
    EXPECT_LT(max_d, 1e-3);
}

TEST(DeltaExchange, ReceiverDropsForeignOwnStaleAndWrongResolutionPackets) {
    Map m(map_options());
    Integrator integ(m);
    ex::DeltaReceiver rx(integ, team_receiver(), kKey);
    const std::vector<ex::DeltaEntry> e = {{{1, 1, 1}, 200}};
    auto pkt = [&](std::uint16_t origin, std::uint32_t seq) { return ex::encode_packet(header(origin, seq), e, kKey, 8); };
    auto recv = [&](const std::vector<std::uint8_t>& p) { return rx.receive(p.data(), p.size()); };
    EXPECT_EQ(recv(pkt(9, 0)), ex::PacketStatus::UnknownOrigin);
    EXPECT_EQ(recv(pkt(2, 0)), ex::PacketStatus::OwnOrigin);
    EXPECT_EQ(recv(pkt(1, 5000)), ex::PacketStatus::Applied);
    EXPECT_EQ(recv(pkt(1, 5000)), ex::PacketStatus::Duplicate);
    EXPECT_EQ(recv(pkt(1, 904)), ex::PacketStatus::Stale);  // 4096 behind the newest
    EXPECT_EQ(recv(pkt(1, 905)), ex::PacketStatus::Applied);
    EXPECT_EQ(recv(pkt(3, 0)), ex::PacketStatus::Applied);  // windows are per origin
    auto h = header(1, 6000);
    h.resolution_tag = ex::resolution_tag(0.2);
    const auto coarse = ex::encode_packet(h, e, kKey, 8);
    EXPECT_EQ(recv(coarse), ex::PacketStatus::WrongResolution);
    rx.apply();
    EXPECT_EQ(rx.stats().applied, 3u);
    EXPECT_EQ(m.num_voxels(), 1u);
}

// ---------------------------------------------------------------------------------------------------
// Sessions, wrap-around, restarts and bounds (docs/exchange-protocol.md)

ex::PacketHeader session_header(std::uint16_t origin, std::uint32_t session, std::uint32_t seq) {
    ex::PacketHeader h = header(origin, seq);
    h.session = session;
    return h;
}

ex::PacketHeader header_of(const std::vector<std::uint8_t>& p) {
    ex::DecodedPacket d;
    EXPECT_EQ(ex::decode_packet(p.data(), p.size(), kKey, 8, d), ex::PacketStatus::Applied);
    return d.header;
}

// A temporary directory, removed with its files.
struct TempDir {
    std::string path;
    TempDir() {
        char tmpl[] = "/tmp/crmap-exchange-XXXXXX";
        path = ::mkdtemp(tmpl) ? tmpl : "";
    }
    ~TempDir() {
        if (!path.empty()) (void)std::system(("rm -rf '" + path + "'").c_str());
    }
};

// The receiver's own restart: it applies the first half of a sender's packets, stages five more that it
// never applies, saves its state (the map at that point is the same Map object, standing for the map
// persisted with the state), and a new receiver restored from the file is fed every packet again,
// shuffled and repeated. Each packet is applied exactly once over both lives: the staged-but-unapplied
// five are applied by the second life, and the map equals one receiver fed the two halves once each.
TEST(DeltaReceiver, RestartWithSavedStateAppliesEachPacketOnce) {
    const Robots r = sent_packets(250, 8);
    const std::size_t n = r.packets.size(), half = n / 2;
    ASSERT_GT(n, 20u);
    TempDir dir;
    ASSERT_FALSE(dir.path.empty());
    const std::string state = dir.path + "/receiver.state";
    std::mt19937 rng(23);
    Map m(map_options());
    {
        Integrator i1(m);
        ex::DeltaReceiver first(i1, team_receiver(), kKey);
        for (std::size_t k = 0; k < half; ++k)
            for (int copy = 0; copy < 2; ++copy) first.receive(r.packets[k].data(), r.packets[k].size());
        first.apply();
        EXPECT_EQ(first.stats().applied, half);
        for (std::size_t k = half; k < half + 5; ++k)
            EXPECT_EQ(first.receive(r.packets[k].data(), r.packets[k].size()), ex::PacketStatus::Applied);
        ex::write_receiver_state(state, first.save_state());
    }  // the receiver "crashes" here with five packets staged
    Integrator i2(m);
    ex::DeltaReceiver second(i2, team_receiver(), kKey);
    const auto saved = ex::read_receiver_state(state);
    second.restore_state(saved.data(), saved.size());
    std::vector<std::size_t> order;
    for (std::size_t k = 0; k < n; ++k)
        for (int copy = 0; copy < 3; ++copy) order.push_back(k);
    std::shuffle(order.begin(), order.end(), rng);
    std::set<std::size_t> applied;
    for (std::size_t k : order) {
        const auto s = second.receive(r.packets[k].data(), r.packets[k].size());
        if (k < half)
            EXPECT_EQ(s, ex::PacketStatus::Duplicate) << k;  // applied in the first life
        else if (s == ex::PacketStatus::Applied)
            EXPECT_TRUE(applied.insert(k).second) << k;
        else
            EXPECT_EQ(s, ex::PacketStatus::Duplicate);
    }
    second.apply();
    EXPECT_EQ(applied.size(), n - half);
    EXPECT_EQ(second.stats().applied, n - half);
    // Independent of the state file: one receiver, each half once, applied at the same two points.
    Map truth(map_options());
    Integrator it(truth);
    ex::DeltaReceiver once(it, team_receiver(), kKey);
    for (std::size_t k = 0; k < half; ++k) once.receive(r.packets[k].data(), r.packets[k].size());
    once.apply();
    for (std::size_t k = half; k < n; ++k) once.receive(r.packets[k].data(), r.packets[k].size());
    once.apply();
    EXPECT_TRUE(crmap_test::snapshot(m) == crmap_test::snapshot(truth));
    // Without the state a restarted receiver would take every replay again: what the state prevents.
    Map blank(map_options());
    Integrator ib(blank);
    ex::DeltaReceiver forgetful(ib, team_receiver(), kKey);
    EXPECT_EQ(forgetful.receive(r.packets[0].data(), r.packets[0].size()), ex::PacketStatus::Applied);
}

// A sender that restarts starts at sequence 0 again in a new random session: every one of its new
// packets is applied, late packets of its previous session are Stale (the new session superseded it,
// also after the receiver's own restart), and a replay of the old session stays Stale.
TEST(DeltaSender, RestartedSenderStartsANewSessionAndEveryPacketIsApplied) {
    Map a(map_options());
    const auto f = recorded_factors(a, Backend::Cpu, 2);
    const std::size_t cut = f.size() / 2;
    ex::SenderOptions so;
    so.origin = 1;
    so.payload_bytes = 250;
    ex::DeltaSender before(so, kKey);
    before.add(f.data(), cut, 0.0);
    const auto p1 = before.poll(0.0);
    ex::DeltaSender after(so, kKey);  // the same robot after a restart: nothing remembered
    after.add(f.data() + cut, f.size() - cut, 1.0);
    const auto p2 = after.poll(1.0);
    ASSERT_GT(p1.size(), 10u);
    ASSERT_GT(p2.size(), 10u);
    EXPECT_NE(before.session(), 0u);
    EXPECT_NE(before.session(), after.session());
    EXPECT_EQ(header_of(p1[0]).sequence, 0u);
    EXPECT_EQ(header_of(p2[0]).sequence, 0u);  // the restart begins at 0 again
    EXPECT_EQ(header_of(p2[0]).session, after.session());
    Map m(map_options());
    Integrator integ(m);
    ex::DeltaReceiver rx(integ, team_receiver(), kKey);
    for (const auto& p : p1) ASSERT_EQ(rx.receive(p.data(), p.size()), ex::PacketStatus::Applied);
    rx.apply();
    for (const auto& p : p2) ASSERT_EQ(rx.receive(p.data(), p.size()), ex::PacketStatus::Applied);
    rx.apply();
    EXPECT_EQ(rx.stats().applied, p1.size() + p2.size());
    EXPECT_EQ(rx.stats().sessions_started, 2u);
    EXPECT_EQ(rx.stats().factors_applied, before.stats().factors_sent + after.stats().factors_sent);
    // Late or replayed packets of the superseded session.
    for (const auto& p : p1) EXPECT_EQ(rx.receive(p.data(), p.size()), ex::PacketStatus::Stale);
    // The same after the receiver's restart: the retired session is part of its state.
    const auto state = rx.save_state();
    Integrator i2(m);
    ex::DeltaReceiver restarted(i2, team_receiver(), kKey);
    restarted.restore_state(state.data(), state.size());
    EXPECT_EQ(restarted.receive(p1[3].data(), p1[3].size()), ex::PacketStatus::Stale);
    EXPECT_EQ(restarted.receive(p2[3].data(), p2[3].size()), ex::PacketStatus::Duplicate);
    EXPECT_EQ(restarted.save_state(), state);  // restore then save gives the same bytes
    // A caller-given session is used as given.
    so.session = 77;
    so.first_sequence = 5;
    ex::DeltaSender given(so, kKey);
    given.add(f.data(), 100, 0.0);
    const auto p3 = given.poll(0.0);
    ASSERT_FALSE(p3.empty());
    EXPECT_EQ(header_of(p3[0]).session, 77u);
    EXPECT_EQ(header_of(p3[0]).sequence, 5u);
}

// One packet with sequence 2^32 − 1 neither locks its origin out (serial-number arithmetic: 0 is
// one after it) nor moves the window when it is just behind the newest.
TEST(DeltaReceiver, SequenceAllOnesDoesNotLockOutTheOrigin) {
    Map m(map_options());
    Integrator integ(m);
    ex::DeltaReceiver rx(integ, team_receiver(), kKey);
    const std::vector<ex::DeltaEntry> e = {{{1, 1, 1}, 200}};
    auto recv = [&](std::uint16_t origin, std::uint32_t session, std::uint32_t seq) {
        const auto p = ex::encode_packet(session_header(origin, session, seq), e, kKey, 8);
        return rx.receive(p.data(), p.size());
    };
    EXPECT_EQ(recv(1, 9, 0xFFFFFFFFu), ex::PacketStatus::Applied);
    for (std::uint32_t s = 0; s < 10; ++s) EXPECT_EQ(recv(1, 9, s), ex::PacketStatus::Applied) << s;
    EXPECT_EQ(recv(1, 9, 0xFFFFFFFFu), ex::PacketStatus::Duplicate);
    EXPECT_EQ(recv(1, 9, 0xFFFFFFF0u), ex::PacketStatus::Applied);  // 26 behind the newest, in the window
    EXPECT_EQ(recv(3, 4, 5), ex::PacketStatus::Applied);
    EXPECT_EQ(recv(3, 4, 0xFFFFFFFFu), ex::PacketStatus::Applied);  // 6 behind 5
    EXPECT_EQ(recv(3, 4, 6), ex::PacketStatus::Applied);            // the window did not move back
    EXPECT_EQ(recv(3, 4, 6u - 4096u), ex::PacketStatus::Stale);      // 4096 behind, across the wrap
    // A sequence half the space away is never taken as newer (RFC 1982 leaves it undefined).
    EXPECT_EQ(recv(3, 4, 6u + 0x80000000u), ex::PacketStatus::Stale);
    rx.apply();
    EXPECT_EQ(rx.stats().applied, 15u);
}

// A receiver that first hears a sender's live session B and then a late or replayed packet of its old
// session A (it joined late, or restarted without its state) takes A as newer, having no order between
// random sessions. A packet of B beyond the highest seen in B cannot have been seen: it resumes B, so the
// live sender is not locked out; A's packets are then applied while new and Stale once seen, and no
// packet is applied twice, also across a save and restore of the state. A version-1 state (superseded
// sessions without their highest) still loads, its superseded sessions Stale for good.
TEST(DeltaReceiver, AnOldSessionsLatePacketDoesNotLockTheLiveSessionOut) {
    Map m(map_options());
    Integrator integ(m);
    ex::DeltaReceiver rx(integ, team_receiver(), kKey);
    const std::vector<ex::DeltaEntry> e = {{{1, 1, 1}, 200}};
    auto packet = [&](std::uint32_t session, std::uint32_t seq) { return ex::encode_packet(session_header(1, session, seq), e, kKey, 8); };
    auto recv = [&](ex::DeltaReceiver& r, std::uint32_t session, std::uint32_t seq) {
        const auto p = packet(session, seq);
        return r.receive(p.data(), p.size());
    };
    const std::uint32_t A = 111, B = 222;
    for (std::uint32_t q = 0; q < 3; ++q) EXPECT_EQ(recv(rx, B, q), ex::PacketStatus::Applied);
    EXPECT_EQ(recv(rx, A, 0), ex::PacketStatus::Applied);  // unknown: it supersedes B
    EXPECT_EQ(recv(rx, B, 1), ex::PacketStatus::Stale);    // seen in B
    EXPECT_EQ(recv(rx, B, 3), ex::PacketStatus::Applied);  // beyond B's highest: B resumes
    EXPECT_EQ(recv(rx, B, 2), ex::PacketStatus::Duplicate);
    EXPECT_EQ(recv(rx, B, 0), ex::PacketStatus::Duplicate);
    EXPECT_EQ(recv(rx, A, 0), ex::PacketStatus::Stale);
    EXPECT_EQ(recv(rx, A, 1), ex::PacketStatus::Applied);  // A's next (never seen) resumes A
    EXPECT_EQ(recv(rx, B, 4), ex::PacketStatus::Applied);
    EXPECT_EQ(recv(rx, B, 3), ex::PacketStatus::Duplicate);
    EXPECT_EQ(rx.stats().sessions_started, 2u);
    EXPECT_EQ(rx.stats().sessions_resumed, 3u);
    rx.apply();
    EXPECT_EQ(rx.stats().applied, 7u);
    EXPECT_EQ(rx.stats().factors_applied, 7u);  // one factor a packet
    // Across the receiver's own restart: the superseded session's highest is part of the state.
    const auto state = rx.save_state();
    Integrator i2(m);
    ex::DeltaReceiver restarted(i2, team_receiver(), kKey);
    restarted.restore_state(state.data(), state.size());
    EXPECT_EQ(restarted.save_state(), state);
    EXPECT_EQ(recv(restarted, A, 1), ex::PacketStatus::Stale);
    EXPECT_EQ(recv(restarted, B, 4), ex::PacketStatus::Duplicate);
    EXPECT_EQ(recv(restarted, A, 2), ex::PacketStatus::Applied);
    // A version-1 state: origin 1 in session B (highest 4, its window holding 0..4) with A superseded.
    std::vector<std::uint8_t> v1 = {'C', 'R', 'M', 'R', 'X', 'W', 'I', 'N'};
    auto put = [&](std::uint64_t v, int bytes) {
        for (int b = 0; b < bytes; ++b) v1.push_back(std::uint8_t(v >> (8 * b)));
    };
    put(1, 4);
    put(4096, 4);
    put(1, 4);
    put(1, 2);
    put(B, 4);
    put(4, 4);
    put(1, 2);
    put(A, 4);
    put(0x1f, 8);
    for (int w = 1; w < 4096 / 64; ++w) put(0, 8);
    unsigned char check[32];
    crypto_generichash(check, 32, v1.data(), v1.size(), nullptr, 0);
    v1.insert(v1.end(), check, check + 32);
    Integrator i3(m);
    ex::DeltaReceiver old(i3, team_receiver(), kKey);
    old.restore_state(v1.data(), v1.size());
    EXPECT_EQ(recv(old, B, 4), ex::PacketStatus::Duplicate);
    EXPECT_EQ(recv(old, A, 50), ex::PacketStatus::Stale);  // its highest was not kept: Stale for good
    EXPECT_EQ(recv(old, B, 5), ex::PacketStatus::Applied);
    // Across the wrap: B's highest 2^32 − 2, superseded, resumed at 1 (3 ahead); 2^32 − 1 was never seen.
    Integrator i4(m);
    ex::DeltaReceiver wrap(i4, team_receiver(), kKey);
    EXPECT_EQ(recv(wrap, B, 0xFFFFFFFEu), ex::PacketStatus::Applied);
    EXPECT_EQ(recv(wrap, A, 7), ex::PacketStatus::Applied);
    EXPECT_EQ(recv(wrap, B, 1), ex::PacketStatus::Applied);
    EXPECT_EQ(recv(wrap, B, 0xFFFFFFFEu), ex::PacketStatus::Duplicate);
    wrap.apply();
    EXPECT_EQ(recv(wrap, B, 0xFFFFFFFFu), ex::PacketStatus::Applied);
    EXPECT_EQ(recv(wrap, B, 0), ex::PacketStatus::Applied);
    // Saved while the resumed session's later packets are staged: received again after a restore, those
    // apply once; the ones applied before the save stay seen.
    const auto staged = wrap.save_state();
    Integrator i5(m);
    ex::DeltaReceiver again(i5, team_receiver(), kKey);
    again.restore_state(staged.data(), staged.size());
    for (const std::uint32_t q : {0xFFFFFFFFu, 0u}) EXPECT_EQ(recv(again, B, q), ex::PacketStatus::Applied) << q;
    for (const std::uint32_t q : {0xFFFFFFFEu, 1u, 0xFFFFFFFFu}) EXPECT_EQ(recv(again, B, q), ex::PacketStatus::Duplicate) << q;
    EXPECT_EQ(recv(again, A, 7), ex::PacketStatus::Stale);
}

// A sender that starts near 2^32 wraps to 0: every packet is applied once, duplicates and reordering
// across the wrap leave the map bit-identical to in-order delivery; a sender that rolls its session
// over every few packets is applied in full when delivered in order.
TEST(DeltaExchange, SequencesWrapAroundAndSessionsRollOver) {
    Map a(map_options());
    const auto f = recorded_factors(a, Backend::Cpu, 2);
    ex::SenderOptions so;
    so.origin = 1;
    so.payload_bytes = 250;
    so.first_sequence = 0xFFFFFFFFu - 9;
    ex::DeltaSender sender(so, kKey);
    sender.add(f.data(), f.size(), 0.0);
    const auto packets = sender.poll(0.0);
    ASSERT_GT(packets.size(), 30u);
    EXPECT_EQ(header_of(packets[9]).sequence, 0xFFFFFFFFu);
    EXPECT_EQ(header_of(packets[10]).sequence, 0u);
    Map once(map_options()), many(map_options());
    Integrator io(once), im(many);
    ex::DeltaReceiver ro(io, team_receiver(), kKey), rm(im, team_receiver(), kKey);
    for (const auto& p : packets) ASSERT_EQ(ro.receive(p.data(), p.size()), ex::PacketStatus::Applied);
    ro.apply();
    std::mt19937 rng(31);
    std::vector<const std::vector<std::uint8_t>*> copies;
    for (const auto& p : packets)
        for (unsigned c = 0; c < 1 + rng() % 5; ++c) copies.push_back(&p);
    std::shuffle(copies.begin(), copies.end(), rng);
    for (const auto* p : copies) rm.receive(p->data(), p->size());
    rm.apply();
    EXPECT_EQ(rm.stats().applied, packets.size());
    EXPECT_EQ(rm.stats().duplicate, copies.size() - packets.size());
    EXPECT_EQ(rm.stats().stale, 0u);
    EXPECT_TRUE(crmap_test::snapshot(many) == crmap_test::snapshot(once));

    so.first_sequence = 0;
    so.session_packets = 7;
    ex::DeltaSender rolling(so, kKey);
    rolling.add(f.data(), f.size(), 0.0);
    const auto rolled = rolling.poll(0.0);
    std::set<std::uint32_t> sessions;
    for (const auto& p : rolled) sessions.insert(header_of(p).session);
    EXPECT_EQ(sessions.size(), (rolled.size() + 6) / 7);
    Map mr(map_options());
    Integrator ir(mr);
    ex::DeltaReceiver rr(ir, team_receiver(), kKey);
    for (const auto& p : rolled) ASSERT_EQ(rr.receive(p.data(), p.size()), ex::PacketStatus::Applied);
    rr.apply();
    EXPECT_EQ(rr.stats().applied, rolled.size());
    EXPECT_EQ(rr.stats().factors_applied, ro.stats().factors_applied);
    // apply() orders by (origin, session, sequence) and the sessions are random, so the products are
    // taken in another order than for one session: equal to float rounding, as in
    // DuplicatesAndReorderingLeaveTheMapBitIdentical.
    const auto sr = crmap_test::snapshot(mr), s1 = crmap_test::snapshot(once);
    ASSERT_EQ(sr.index, s1.index);
    double max_d = 0.0;
    for (std::size_t k = 0; k < sr.mean.size(); ++k) max_d = std::max(max_d, std::fabs(double(sr.mean[k]) - s1.mean[k]));
    EXPECT_LT(max_d, 1e-4);
    so.session_packets = 0;
    EXPECT_THROW(ex::DeltaSender(so, kKey), crmap::ConfigError);
}

// A flood of valid packets, each carrying the most evidence a few entries can (65535 factors per
// entry): an origin's staged evidence never exceeds max_staged_factors, what would exceed it is
// Overloaded and not remembered (a copy after apply() is applied), each origin has its own budget, and
// apply() expands the staged factors in chunks of apply_chunk_factors.
TEST(DeltaReceiver, StagedEvidencePerOriginStaysUnderTheCap) {
    EXPECT_EQ(ex::ReceiverOptions{}.max_staged_factors, std::size_t(4) << 20);
    EXPECT_EQ(ex::ReceiverOptions{}.apply_chunk_factors, std::size_t(1) << 16);
    ex::ReceiverOptions ro = team_receiver();
    ro.max_staged_factors = 500000;
    ro.apply_chunk_factors = 10000;
    Map m(map_options());
    Integrator integ(m);
    ex::DeltaReceiver rx(integ, ro, kKey);
    const std::vector<ex::DeltaEntry> heavy = {{{0, 0, 0}, 130, 65535}, {{1, 0, 0}, 140, 65535}, {{2, 0, 0}, 120, 65535}};
    const std::size_t per_packet = 3 * 65535;
    auto pkt = [&](std::uint16_t origin, std::uint32_t seq) { return ex::encode_packet(session_header(origin, 1, seq), heavy, kKey, 8); };
    std::size_t staged = 0, overloaded = 0;
    for (std::uint32_t seq = 0; seq < 48; ++seq) {
        const auto p = pkt(1, seq);
        const auto s = rx.receive(p.data(), p.size());
        staged += s == ex::PacketStatus::Applied;
        overloaded += s == ex::PacketStatus::Overloaded;
        ASSERT_LE(rx.staged_factors(1), ro.max_staged_factors) << seq;
    }
    EXPECT_EQ(staged, 2u);  // 2 × 196,605 ≤ 500,000 < 3 × 196,605
    EXPECT_EQ(overloaded, 46u);
    EXPECT_EQ(rx.stats().overloaded, 46u);
    EXPECT_EQ(rx.staged_factors(1), 2 * per_packet);
    const auto other = pkt(3, 0);  // another origin's budget is its own
    EXPECT_EQ(rx.receive(other.data(), other.size()), ex::PacketStatus::Applied);
    rx.apply();
    EXPECT_EQ(rx.staged_factors(1), 0u);
    EXPECT_EQ(rx.stats().factors_applied, 3 * per_packet);
    EXPECT_EQ(rx.stats().chunks_applied, (3 * per_packet + 9999) / 10000);
    EXPECT_EQ(m.num_voxels(), 3u);
    // An Overloaded packet was not marked as seen; a staged one was.
    const auto again = pkt(1, 2), dup = pkt(1, 0);
    EXPECT_EQ(rx.receive(again.data(), again.size()), ex::PacketStatus::Applied);
    EXPECT_EQ(rx.receive(dup.data(), dup.size()), ex::PacketStatus::Duplicate);
    // A packet larger than the cap never fits.
    ro.max_staged_factors = 100000;
    ex::DeltaReceiver small(integ, ro, kKey);
    const auto big = pkt(1, 0);
    EXPECT_EQ(small.receive(big.data(), big.size()), ex::PacketStatus::Overloaded);
    // Many small packets: the packet count is bounded too.
    ex::ReceiverOptions few = team_receiver();
    few.max_staged_packets = 3;
    ex::DeltaReceiver counted(integ, few, kKey);
    std::size_t taken = 0;
    for (std::uint32_t seq = 0; seq < 10; ++seq) {
        const auto p = ex::encode_packet(session_header(1, 1, seq), {{{0, 0, 0}, 130}}, kKey, 8);
        taken += counted.receive(p.data(), p.size()) == ex::PacketStatus::Applied;
    }
    EXPECT_EQ(taken, 3u);
    EXPECT_EQ(counted.stats().overloaded, 7u);
    ro.apply_chunk_factors = 0;
    EXPECT_THROW(ex::DeltaReceiver(integ, ro, kKey), crmap::ConfigError);
    ro = team_receiver();
    ro.window = 4096 + 64;  // not a power of two: sequence mod window would jump at the wrap
    EXPECT_THROW(ex::DeltaReceiver(integ, ro, kKey), crmap::ConfigError);
    ro = team_receiver();
    ro.retired_sessions = 0;  // a forgotten session's late packets would supersede its successor
    EXPECT_THROW(ex::DeltaReceiver(integ, ro, kKey), crmap::ConfigError);
    ro = team_receiver();
    ro.team.clear();  // would refuse every packet as an unknown origin
    EXPECT_THROW(ex::DeltaReceiver(integ, ro, kKey), crmap::ConfigError);
}

// Receiver state bytes: every corruption and truncation is a FormatError naming an offset, a state
// of another window a ConfigError, restoring over staged packets a ConfigError, and a failed restore
// changes nothing. The file helper replaces the file whole and leaves no temporary behind.
TEST(DeltaReceiver, StateBytesAreCheckedVersionedAndWrittenAtomically) {
    Map m(map_options());
    Integrator integ(m);
    ex::DeltaReceiver rx(integ, team_receiver(), kKey);
    const std::vector<ex::DeltaEntry> e = {{{1, 1, 1}, 200}};
    for (std::uint32_t s : {1u, 2u, 3u, 70u})
        for (std::uint32_t q = 0; q < 5; ++q) {
            const auto p = ex::encode_packet(session_header(1, s, q * 7), e, kKey, 8);
            rx.receive(p.data(), p.size());
        }
    const auto p3 = ex::encode_packet(session_header(3, 5, 100), e, kKey, 8);
    rx.receive(p3.data(), p3.size());
    rx.apply();
    const auto state = rx.save_state();
    Map m2(map_options());
    Integrator i2(m2);
    ex::DeltaReceiver fresh(i2, team_receiver(), kKey);
    const auto empty = fresh.save_state();
    for (std::size_t byte = 0; byte < state.size(); byte += 3) {
        auto bad = state;
        bad[byte] ^= 0x10;
        EXPECT_THROW(fresh.restore_state(bad.data(), bad.size()), crmap::FormatError) << byte;
    }
    for (std::size_t n = 0; n < state.size(); n += 5) EXPECT_THROW(fresh.restore_state(state.data(), n), crmap::FormatError) << n;
    EXPECT_EQ(fresh.save_state(), empty);  // unchanged by the failures
    // A state whose check is right but whose counts lie: refused before anything is allocated.
    std::vector<std::uint8_t> liar(state.begin(), state.begin() + 16);
    liar.insert(liar.end(), {0xff, 0xff, 0xff, 0xff});
    unsigned char check[32];
    crypto_generichash(check, 32, liar.data(), liar.size(), nullptr, 0);
    liar.insert(liar.end(), check, check + 32);
    try {
        fresh.restore_state(liar.data(), liar.size());
        ADD_FAILURE() << "a lying origin count was accepted";
    } catch (const crmap::FormatError& err) {
        EXPECT_NE(std::string(err.what()).find("offset 20"), std::string::npos) << err.what();
    }
    ex::ReceiverOptions wide = team_receiver();
    wide.window = 8192;
    ex::DeltaReceiver other(i2, wide, kKey);
    EXPECT_THROW(other.restore_state(state.data(), state.size()), crmap::ConfigError);
    fresh.restore_state(state.data(), state.size());
    EXPECT_EQ(fresh.save_state(), state);
    const auto p1 = ex::encode_packet(session_header(1, 1, 0), e, kKey, 8);  // session 1 was superseded
    EXPECT_EQ(fresh.receive(p1.data(), p1.size()), ex::PacketStatus::Stale);
    const auto staged = ex::encode_packet(session_header(3, 5, 101), e, kKey, 8);
    EXPECT_EQ(fresh.receive(staged.data(), staged.size()), ex::PacketStatus::Applied);
    EXPECT_THROW(fresh.restore_state(state.data(), state.size()), crmap::ConfigError);

    TempDir dir;
    ASSERT_FALSE(dir.path.empty());
    const std::string path = dir.path + "/rx.state";
    ex::write_receiver_state(path, empty);
    ex::write_receiver_state(path, state);  // replaces it whole
    EXPECT_EQ(ex::read_receiver_state(path), state);
    std::size_t files = 0;
    for (const auto& entry : std::filesystem::directory_iterator(dir.path)) files += entry.is_regular_file();
    EXPECT_EQ(files, 1u);
    EXPECT_THROW(ex::write_receiver_state(dir.path + "/no/such/dir/rx.state", state), crmap::IoError);
    EXPECT_THROW(ex::read_receiver_state(dir.path + "/missing"), crmap::IoError);
    // Bounded: a directory, a file over the bound and an endless device are refused by name.
    auto refusal = [](const std::string& p, std::size_t max_bytes) {
        try {
            ex::read_receiver_state(p, max_bytes);
        } catch (const crmap::IoError& err) {
            return std::string(err.what());
        }
        return std::string("read");
    };
    EXPECT_NE(refusal(dir.path, ex::kDefaultMaxStateBytes).find("is a directory"), std::string::npos);
    EXPECT_NE(refusal(path, state.size() - 1).find("more than the"), std::string::npos);
    EXPECT_EQ(ex::read_receiver_state(path, state.size()), state);
    EXPECT_NE(refusal("/dev/zero", 1 << 20).find("more than the 1048576 bytes"), std::string::npos);
}

// Version-2 packets (no session) are authentic but refused: with no session a receiver could not tell
// a restarted sender from a replay.
TEST(DeltaPacket, PreviousVersionIsRefusedAsWrongVersion) {
    auto p = ex::encode_packet(header(1, 3), {{{1, 2, 3}, 50}}, kKey, 8);
    EXPECT_EQ(p[0], ex::kPacketVersion);
    std::vector<std::uint8_t> body(p.begin(), p.end() - 8);
    body[0] = 2;
    unsigned char t[32];
    crypto_auth_hmacsha512256(t, body.data(), body.size(), kKey.data());
    body.insert(body.end(), t, t + 8);
    ex::DecodedPacket d;
    EXPECT_EQ(ex::decode_packet(body.data(), body.size(), kKey, 8, d), ex::PacketStatus::WrongVersion);
    Map m(map_options());
    Integrator integ(m);
    ex::DeltaReceiver rx(integ, team_receiver(), kKey);
    EXPECT_EQ(rx.receive(body.data(), body.size()), ex::PacketStatus::WrongVersion);
    EXPECT_EQ(rx.stats().wrong_version, 1u);
    EXPECT_EQ(ex::to_string(ex::PacketStatus::WrongVersion), "wrong version");
    EXPECT_EQ(ex::to_string(ex::PacketStatus::Overloaded), "overloaded");
}

// Quantised factors against exact double products (exchange.md anchors: after 100 factors, 6 bits
// mean |Δ mean| ≤ 3e-3, max ≤ 1.5e-2): the first 100 real K1 factors of each voxel that received at
// least 100, in the order they were applied, from the prior.
TEST(DeltaExchange, QuantisedFactorsStayCloseToExactProducts) {
    Map a(map_options());
    std::map<std::tuple<int, int, int>, std::vector<crm_factor>> by_voxel;
    for (const AppliedFactor& g : recorded_factors(a, Backend::Cpu, 4)) by_voxel[{g.voxel.i, g.voxel.j, g.voxel.k}].push_back(g.factor);
    std::vector<std::vector<crm_factor>> runs_of_100;
    for (auto& [key, run] : by_voxel)
        if (run.size() >= 100) runs_of_100.emplace_back(run.begin(), run.begin() + 100);
    ASSERT_GE(runs_of_100.size(), 100u);
    const int n_levels = 50;
    const std::vector<float>& prior = a.prior_belief();
    auto mean_after = [&](const std::vector<crm_factor>& run, const ex::FactorCodec* codec, bool feedback = false) {
        std::vector<double> p(prior.begin(), prior.end());
        double owed = 0.0;
        for (const crm_factor& f : run) {
            const crm_factor g = codec ? codec->decode(feedback ? codec->encode(f, &owed) : codec->encode(f)) : f;
            double s = 0.0;
            for (int j = 0; j < n_levels; ++j) {
                p[std::size_t(j)] *= double(g.a) * (j / double(n_levels - 1)) + double(g.b);
                s += p[std::size_t(j)];
            }
            for (double& v : p) v /= s;
        }
        double m = 0.0;
        for (int j = 0; j < n_levels; ++j) m += p[std::size_t(j)] * (j / double(n_levels - 1));
        return m;
    };
    for (int bits : {6, 8})
        for (const bool feedback : {false, true}) {
            const ex::FactorCodec codec(ex::CodecOptions{bits, 8.0});
            double sum = 0.0, worst = 0.0;
            const auto runs = double(runs_of_100.size());
            for (const auto& run : runs_of_100) {
                const double d = std::fabs(mean_after(run, &codec, feedback) - mean_after(run, nullptr));
                sum += d;
                worst = std::max(worst, d);
            }
            std::printf("codes of %d bits%s: mean |d mean| %.2e, max %.2e over %zu voxels' first 100 factors\n", bits,
                        feedback ? " with error feedback" : "", sum / runs, worst, runs_of_100.size());
            EXPECT_LE(sum / runs, bits == 6 ? 3e-3 : 1e-3);
            EXPECT_LE(worst, bits == 6 ? 1.5e-2 : 3e-3);
        }
}

// Dense frames end to end: a wall scanned twice with 861 rays at 0.1 m gives each voxel near it tens of
// weak factors, handed to the sender as the factor sink makes them (one call per ray here) and sent by
// one poll(); the receiver's map against the same factors applied exactly. Rounded to the nearest code
// one by one they were lost together (max |Δ mean| 0.033 at 6 bits, 0.010 at 8); with error feedback
// each voxel's sum of log L arrives to half a step. The bounds lie between the two.
TEST(DeltaExchange, OneDenseFrameArrivesCloseToItsExactFactors) {
    std::vector<double> wall;
    for (int i = -20; i <= 20; ++i)
        for (int k = -10; k <= 10; ++k) wall.insert(wall.end(), {2.0, 0.025 * i, 1.0 + 0.025 * k});
    Map own(map_options());
    Integrator integ(own);  // the default (sequential) backend: the sink is called once per ray
    std::vector<std::vector<AppliedFactor>> calls;
    std::vector<AppliedFactor> factors;
    integ.set_factor_sink([&](const AppliedFactor* f, std::size_t n) {
        calls.emplace_back(f, f + n);
        factors.insert(factors.end(), f, f + n);
    });
    for (int scan = 0; scan < 2; ++scan)
        crmap::sensors::integrate_points(integ, crmap::PointSpan(wall.data(), wall.size() / 3), {0.0, 0.0, 1.0},
                                         crmap::sensors::LidarModel{});
    ASSERT_GE(calls.size(), 2u * 861u);
    for (const int bits : {6, 8}) {
        ex::SenderOptions so;
        so.origin = 1;
        so.codec.code_bits = bits;
        ex::DeltaSender sender(own, so, kKey);
        for (const auto& call : calls) sender.add(call.data(), call.size(), 0.0);  // as the sink hands them over
        Map got(map_options()), exact(map_options());
        Integrator ig(got), ie(exact);
        ex::DeltaReceiver rx(ig, team_receiver(), kKey);
        for (const auto& p : sender.poll(0.0)) ASSERT_EQ(rx.receive(p.data(), p.size()), ex::PacketStatus::Applied);
        rx.apply();
        ie.apply_factors(factors.data(), factors.size());
        double worst = 0.0;
        exact.for_each_voxel([&](const crmap::VoxelView& v) {
            const crmap::Vec3 c = exact.center_of(v.index);
            float m = 0.0f;
            got.mean(crmap::PointSpan(&c.x, 1), &m);
            worst = std::max(worst, std::fabs(double(m) - double(v.mean)));
        });
        std::printf("two dense scans, %d-bit codes: max |d mean| %.4f over %zu voxels (%zu never sent: all their factors near L = 1)\n",
                    bits, worst, exact.num_voxels(), exact.num_voxels() - got.num_voxels());
        EXPECT_LE(worst, bits == 6 ? 0.02 : 0.007);
    }
}

// A voxel that many rays pass and a few end in (0.2 m, 1 m from the sensor: 800 rays to a wall at 6 m
// through it, 60 returns in it, in random order). Its packets hold a histogram of codes, which has no
// order; applied one code after another (every pass-through first, and at 250 B its codes span
// packets) its high levels were floored before the returns came, and the receiver read 0.99
// (OCCUPIED) where the sender read 0.07 (FREE). Interleaved as the receiver applies them now, they
// agree to the codec's precision.
TEST(DeltaExchange, AVoxelsPassesAndReturnsArriveInterleaved) {
    std::mt19937 rng(1);
    std::uniform_real_distribution<double> angle(-0.07, 0.07);
    std::normal_distribution<double> noise(0.0, 0.02);
    std::vector<double> points;
    std::vector<int> kinds(860, 0);
    for (int n = 0; n < 60; ++n) kinds[std::size_t(n)] = 1;
    std::shuffle(kinds.begin(), kinds.end(), rng);
    for (const int hit : kinds) {
        const double a = angle(rng), b = angle(rng);
        crmap::Vec3 d{1.0, std::tan(a), std::tan(b)};
        const double len = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z), r = hit ? 1.0 + noise(rng) : 6.0;
        points.insert(points.end(), {d.x / len * r, d.y / len * r, d.z / len * r});
    }
    crmap::MapOptions mo = map_options();
    mo.voxel_size_m = 0.2;
    crmap::sensors::LidarModel lidar;
    lidar.max_range_m = 10.0;
    for (const int bits : {6, 8, 12}) {
        Map own(mo), got(mo);
        Integrator integ(own), ig(got);  // the sender's map in ray order (sequential)
        ex::SenderOptions so;
        so.origin = 1;
        so.codec.code_bits = bits;
        ex::DeltaSender sender(own, so, kKey);
        integ.set_factor_sink([&](const AppliedFactor* f, std::size_t n) { sender.add(f, n, 0.0); });
        crmap::sensors::integrate_points(integ, crmap::PointSpan(points.data(), points.size() / 3), {0.0, 0.0, 0.0}, lidar);
        ex::DeltaReceiver rx(ig, team_receiver(), kKey);
        for (const auto& p : sender.poll(0.0)) ASSERT_EQ(rx.receive(p.data(), p.size()), ex::PacketStatus::Applied);
        rx.apply();
        const double q[] = {1.0, 0.0, 0.0};
        float sent = 0.0f, received = 0.0f;
        crmap::VoxelState s_sent, s_received;
        own.mean(crmap::PointSpan(q, 1), &sent);
        got.mean(crmap::PointSpan(q, 1), &received);
        own.state(crmap::PointSpan(q, 1), &s_sent);
        got.state(crmap::PointSpan(q, 1), &s_received);
        EXPECT_LT(sent, 0.2f);
        EXPECT_NEAR(received, sent, 0.005) << bits << " bits";  // measured: within 2e-4 at every width
        EXPECT_EQ(s_received, s_sent) << bits << " bits";
    }
}

// Many frames end to end: the wall scanned 20 times (a new noise draw each), the sender polled after
// every scan as a robot does, the receiver's map against the sender's own. Each poll forgetting what the
// voxels owed (max_owed_voxels 0, what every poll did before) loses the weak factors of every frame
// (max |Δ mean| 0.049 at 6 bits, 0.018 at 8; the test prints them); carried across polls, a voxel's
// sum of log L arrives to half a step however many frames it took (0.014 and 0.003).
TEST(DeltaExchange, ManyFramesArriveCloseToTheSendersMap) {
    std::mt19937 rng(3);
    std::normal_distribution<double> noise(0.0, 0.02);
    std::vector<std::vector<double>> scans(20);
    for (auto& wall : scans)
        for (int i = -30; i <= 30; ++i)
            for (int k = -10; k <= 10; ++k) wall.insert(wall.end(), {4.0 + noise(rng), 0.05 * i, 1.0 + 0.05 * k});
    for (const int bits : {6, 8}) {
        double worst[2] = {0.0, 0.0};
        for (const std::size_t max_owed : {std::size_t(0), ex::SenderOptions{}.max_owed_voxels}) {
            Map own(map_options()), got(map_options());
            crmap::IntegratorOptions io;
            io.backend = crmap::Backend::Cpu;
            Integrator integ(own, io), ig(got);
            ex::SenderOptions so;
            so.origin = 1;
            so.codec.code_bits = bits;
            so.max_owed_voxels = max_owed;
            ex::DeltaSender sender(own, so, kKey);
            integ.set_factor_sink([&](const AppliedFactor* f, std::size_t n) { sender.add(f, n, 0.0); });
            ex::DeltaReceiver rx(ig, team_receiver(), kKey);
            for (std::size_t t = 0; t < scans.size(); ++t) {
                crmap::sensors::integrate_points(integ, crmap::PointSpan(scans[t].data(), scans[t].size() / 3), {0.0, 0.0, 1.0},
                                                 crmap::sensors::LidarModel{});
                for (const auto& p : sender.poll(double(t))) ASSERT_EQ(rx.receive(p.data(), p.size()), ex::PacketStatus::Applied);
                rx.apply();
            }
            double& w = worst[max_owed == 0 ? 0 : 1];
            own.for_each_voxel([&](const crmap::VoxelView& v) {
                const crmap::Vec3 c = own.center_of(v.index);
                float m = 0.0f;
                got.mean(crmap::PointSpan(&c.x, 1), &m);
                w = std::max(w, std::fabs(double(m) - double(v.mean)));
            });
        }
        std::printf("20 scans, a poll after each, %d-bit codes: max |d mean| %.4f forgetting the rounding at each poll, %.4f carrying it\n",
                    bits, worst[0], worst[1]);
        EXPECT_LE(worst[1], bits == 6 ? 0.03 : 0.008);
        EXPECT_LT(worst[1], 0.5 * worst[0]);
    }
}

// Error feedback keeps a voxel's sum of log L within half a step of the exact sum, however weak each
// factor: a thousand factors of 0.3 steps each, which the nearest code rounds to L = 1 one by one.
TEST(FactorCodec, ErrorFeedbackKeepsTheSumOfLogRatios) {
    const ex::FactorCodec c(ex::CodecOptions{6, 8.0});
    std::mt19937 rng(5);
    std::uniform_real_distribution<double> weak(0.05, 0.45), any(-8.0, 8.0);
    for (const bool mixed : {false, true}) {
        double owed = 0.0, exact = 0.0, sent = 0.0, nearest = 0.0;
        for (int n = 0; n < 1000; ++n) {
            const double log_l = (mixed && n % 3 == 0 ? any(rng) : weak(rng) * c.step()) * (n % 7 == 0 ? -1.0 : 1.0);
            const double l = std::exp(log_l);
            const crm_factor f = l >= 1.0 ? crm_factor{float(1.0 - 1.0 / l), float(1.0 / l)} : crm_factor{float(l - 1.0), 1.0f};
            const double f_log_l = std::log((double(f.a) + double(f.b)) / double(f.b));  // as the float factor holds it
            exact += f_log_l;
            sent += c.log_ratio(c.encode(f, &owed));
            nearest += c.log_ratio(c.encode(f));
            ASSERT_LE(std::fabs(owed), c.step() / 2 + 1e-12);
            ASSERT_NEAR(sent + owed, exact, 1e-9);
        }
        EXPECT_LE(std::fabs(sent - exact), c.step() / 2 + 1e-9) << mixed;
        if (!mixed) {
            EXPECT_GT(std::fabs(nearest - exact), 100 * c.step());  // nearest codes lose them
        }
    }
    double owed = 0.25;
    EXPECT_EQ(c.encode({-1.0f, 1.0f}, &owed), 0u);  // exact codes leave what is owed
    EXPECT_EQ(c.encode({1.0f, 0.0f}, &owed), c.infinite_code());
    EXPECT_EQ(owed, 0.25);
    EXPECT_EQ(c.encode({1.0f, 1e-30f}, &owed), c.infinite_code() - 1);  // clamped: nothing carried
    EXPECT_EQ(owed, 0.0);
}

TEST(LossyChannel, LossRepeatsAndDuplicationMatchTheirRates) {
    ex::ChannelOptions o;
    o.loss = 0.3;
    o.repeats = 4;
    o.duplicate = 0.1;
    o.max_delay_s = 0.5;
    o.seed = 42;
    ex::LossyChannel ch(o);
    const std::size_t n = 20000;
    std::set<std::uint32_t> got;
    std::size_t deliveries = 0, out_of_order = 0;
    std::uint32_t last = 0;
    for (std::uint32_t k = 0; k < n; ++k) {
        std::vector<std::uint8_t> p(4);
        std::memcpy(p.data(), &k, 4);
        ch.send(p, 0.01 * k);
        for (const auto& d : ch.receive(0.01 * k)) {
            std::uint32_t id;
            std::memcpy(&id, d.data(), 4);
            got.insert(id);
            out_of_order += id < last;
            last = id;
            ++deliveries;
        }
    }
    for (const auto& d : ch.receive(1e9)) {
        std::uint32_t id;
        std::memcpy(&id, d.data(), 4);
        got.insert(id);
        ++deliveries;
    }
    // P(a packet never arrives) = 0.3^4 = 0.81 %: at least 99 % arrive (3σ margin at n = 20,000).
    EXPECT_GE(double(got.size()) / n, 0.99);
    EXPECT_NEAR(double(ch.stats().lost) / ch.stats().copies, 0.3, 0.01);
    EXPECT_NEAR(double(ch.stats().duplicated) / (ch.stats().copies - ch.stats().lost), 0.1, 0.01);
    EXPECT_EQ(deliveries, ch.stats().delivered);
    EXPECT_GT(out_of_order, 1000u);  // delays of up to 50 send intervals reorder
    ex::ChannelOptions bad;
    bad.loss = 1.5;
    EXPECT_THROW(ex::LossyChannel{bad}, crmap::ConfigError);
    ex::ChannelOptions endless;  // a burst that is entered and never left
    endless.burst_enter = 0.1;
    endless.burst_exit = 0.0;
    EXPECT_THROW(ex::LossyChannel{endless}, crmap::ConfigError);
}

// Every entry fits a packet of its own (payload_bytes below the largest one-entry packet is refused at
// construction), so poll() sends whatever is pending, however far apart the voxels lie; a voxel
// beyond the delta range is the map outgrowing what packets address: its factor stays local and is
// counted, and the integration that produced it does not fail.
TEST(DeltaSender, EveryEntryFitsAPacketAndVoxelsBeyondTheDeltaRangeStayLocal) {
    ex::SenderOptions so;
    so.origin = 1;
    so.tag_bytes = 12;
    so.payload_bytes = 43;
    EXPECT_THROW(ex::DeltaSender(so, kKey), crmap::ConfigError);
    so.payload_bytes = 44;  // the largest one-entry packet with 12 tag bytes and 8-bit codes
    ex::DeltaSender sender(so, kKey);
    const crm_factor f{0.5f, 1.0f};
    std::vector<AppliedFactor> factors;
    for (int n = 0; n < 50; ++n) factors.push_back({{n, 0, 0}, f});
    factors.push_back({{ex::kMaxDeltaIndex, -ex::kMaxDeltaIndex, ex::kMaxDeltaIndex}, f});  // the far corner
    factors.push_back({{ex::kMaxDeltaIndex + 1, 0, 0}, f});                                 // beyond it
    sender.add(factors.data(), factors.size(), 0.0);
    EXPECT_EQ(sender.stats().factors_out_of_range, 1u);
    EXPECT_EQ(sender.pending_factors(), 51u);
    const auto packets = sender.poll(0.0);
    EXPECT_EQ(sender.pending_factors(), 0u);
    EXPECT_EQ(sender.stats().factors_sent, 51u);
    Map m(map_options());
    Integrator integ(m);
    ex::ReceiverOptions ro = team_receiver();
    ro.tag_bytes = 12;
    ex::DeltaReceiver rx(integ, ro, kKey);
    for (const auto& p : packets) {
        EXPECT_LE(p.size(), 44u);
        EXPECT_EQ(rx.receive(p.data(), p.size()), ex::PacketStatus::Applied);
    }
    rx.apply();
    EXPECT_EQ(rx.stats().factors_applied, 51u);
    // Through the factor sink: a ray that ends beyond the delta range integrates, its in-range factors go out.
    crmap::MapOptions fine = map_options();
    fine.voxel_size_m = 0.01;
    Map robot(fine);
    Integrator ri(robot);
    ex::SenderOptions own;
    own.origin = 1;
    ex::DeltaSender out(robot, own, kKey);  // the map's voxel size, not the options' 0.1 m
    EXPECT_EQ(out.options().voxel_size_m, 0.01);
    ri.set_factor_sink([&](const AppliedFactor* a, std::size_t n) { out.add(a, n, 0.0); });
    const double edge_m = ex::kMaxDeltaIndex * 0.01;
    const double points[] = {edge_m + 0.3, 0.0, 0.0};
    const double origin[] = {edge_m - 0.3, 0.0, 0.0};
    crmap::sensors::LidarModel lidar;
    const auto stats = crmap::sensors::integrate_points(ri, crmap::PointSpan(points, 1), {origin[0], origin[1], origin[2]}, lidar);
    EXPECT_EQ(stats.returns, 1u);
    EXPECT_GT(out.stats().factors_out_of_range, 0u);
    EXPECT_GT(out.pending_factors(), 0u);
    EXPECT_EQ(out.stats().factors_added, stats.voxel_updates);
}

// Error feedback across polls: a voxel given one weak factor per frame, each nearer L = 1 than the next
// code, and polled after every frame, reaches a teammate with the product of its factors (within half
// a code step of log L), not at the prior; beyond max_owed_voxels the least recently added voxels are
// forgotten, and at 0 every voxel's rounding is forgotten at each poll, as each poll used to.
TEST(DeltaSender, WeakFactorsOfManyFramesAddUpAcrossPolls) {
    const double log_l = 0.3 * ex::FactorCodec(ex::CodecOptions{}).step();  // each rounds to L = 1 alone
    const double l = std::exp(log_l);
    const crm_factor weak{float(1.0 - 1.0 / l), float(1.0 / l)};
    const double weak_log_l = std::log((double(weak.a) + double(weak.b)) / double(weak.b));
    // The voxels that reach a receiver after `frames` polls, and the log L they carry in all.
    auto run = [&](std::size_t max_owed, int voxels, int frames) {
        ex::SenderOptions so;
        so.origin = 1;
        so.max_owed_voxels = max_owed;
        ex::DeltaSender sender(so, kKey);
        std::map<std::tuple<int, int, int>, double> sent;
        for (int t = 0; t < frames; ++t) {
            for (int v = 0; v < voxels; ++v) {
                const AppliedFactor f{{v, 0, 0}, weak};
                sender.add(&f, 1, double(t));
            }
            for (const auto& p : sender.poll(double(t))) {
                ex::DecodedPacket d;
                EXPECT_EQ(ex::decode_packet(p.data(), p.size(), kKey, so.tag_bytes, d), ex::PacketStatus::Applied);
                for (const ex::DeltaEntry& e : d.entries)
                    sent[{e.voxel.i, e.voxel.j, e.voxel.k}] += e.count * sender.codec().log_ratio(e.code);
            }
        }
        return sent;
    };
    const int frames = 100;
    const auto all = run(ex::SenderOptions{}.max_owed_voxels, 8, frames);
    ASSERT_EQ(all.size(), 8u);
    for (const auto& [voxel, sum] : all) EXPECT_NEAR(sum, frames * weak_log_l, ex::FactorCodec(ex::CodecOptions{}).step() / 2 + 1e-9);
    EXPECT_TRUE(run(0, 8, frames).empty());  // rounded away frame by frame
    // Four carried at most: three voxels lose nothing; eight lose part of what each owes whenever a
    // trim forgets it, and none is sent more than its factors hold.
    const double half_step = ex::FactorCodec(ex::CodecOptions{}).step() / 2 + 1e-9;
    const auto few = run(4, 3, frames);
    ASSERT_EQ(few.size(), 3u);
    for (const auto& [voxel, sum] : few) EXPECT_NEAR(sum, frames * weak_log_l, half_step);
    const auto bounded = run(4, 8, frames);
    double total = 0.0;
    for (const auto& [voxel, sum] : bounded) {
        EXPECT_LE(sum, frames * weak_log_l + half_step);
        total += sum;
    }
    EXPECT_GT(total, 0.0);
    EXPECT_LT(total, 8 * frames * weak_log_l - 1.0);
}

TEST(DeltaSender, BudgetLimitsTheRateAndAgeingLetsEverythingThrough) {
    Map a(map_options());
    const auto f = recorded_factors(a, Backend::Cpu, 1);
    ex::SenderOptions so;
    so.origin = 1;
    so.payload_bytes = 56;
    so.codec.code_bits = 6;
    so.tag_bytes = 4;
    so.budget_bytes_per_s = 56.0 * 3;  // three 56-byte packets a second
    ex::DeltaSender s(so, kKey);
    s.add(f.data(), f.size(), 0.0);
    std::size_t bytes = 0;
    for (int t = 0; t <= 100; ++t)
        for (const auto& p : s.poll(double(t))) {
            EXPECT_LE(p.size(), 56u);
            bytes += p.size();
        }
    EXPECT_LE(double(bytes), 56.0 * 3 * 101);
    EXPECT_GT(s.stats().packets_sent, 250u);
    EXPECT_GT(s.pending_factors(), 0u);  // 100 s at 168 B/s cannot carry one sweep
    so.budget_bytes_per_s = 0.0;
    ex::DeltaSender all(so, kKey);
    all.add(f.data(), f.size(), 0.0);
    const auto packets = all.poll(0.0);
    EXPECT_EQ(all.pending_factors(), 0u);
    std::size_t total = 0;
    for (const auto& p : packets) total += p.size();
    std::printf("one sweep: %zu factors (%zu non-unit) in %zu packets of <= 56 B: %.3f B per voxel update\n", f.size(),
                all.stats().factors_sent, packets.size(), double(total) / double(f.size()));
    const AppliedFactor bad[2] = {{{0, 0, 0}, {0.5f, 0.5f}}, {{0, 0, 1}, {0.5f, -0.5f}}};
    const std::size_t before = all.stats().factors_added;
    EXPECT_THROW(all.add(bad, 2, 1.0), crmap::ConfigError);
    EXPECT_EQ(all.pending_factors(), 0u);
    EXPECT_EQ(all.stats().factors_added, before);
}

// Scan mode: the sender puts a queued scan first, in one packet; a receiver with a scan handler gets it
// once (duplicates dropped as for deltas), one without drops it as Unsupported; rays integrated with
// report_to_sink = false never reach the factor sink.
TEST(ScanMode, ScansTravelOnceAndNeverReachTheSink) {
    ex::SenderOptions so;
    so.origin = 1;
    so.payload_bytes = 250;
    ex::DeltaSender sender(so, kKey);
    ex::PlanarScan scan;
    scan.x_m = 1.0, scan.y_m = 2.0, scan.angle_step_rad = M_PI / 180, scan.first_angle_rad = -M_PI / 2;
    for (int n = 0; n < 181; ++n) scan.ranges_m.push_back(3.0 + 0.01 * n);
    EXPECT_LE(sender.scan_packet_bytes(scan), 250u);
    sender.add_scan(scan);
    const AppliedFactor f{{5, 5, 0}, {0.5f, 0.5f}};
    sender.add(&f, 1, 0.0);
    EXPECT_GT(sender.voxel_packet_bytes(&f, 1), 0u);
    const auto packets = sender.poll(0.0);
    ASSERT_EQ(packets.size(), 2u);
    EXPECT_TRUE(ex::is_scan_packet(packets[0].data(), packets[0].size()));
    EXPECT_EQ(sender.stats().scans_sent, 1u);
    Map m(map_options());
    Integrator integ(m);
    bool sink_called = false;
    integ.set_factor_sink([&](const AppliedFactor*, std::size_t) { sink_called = true; });
    ex::DeltaReceiver rx(integ, team_receiver(), kKey);
    EXPECT_EQ(rx.receive(packets[0].data(), packets[0].size()), ex::PacketStatus::Unsupported);
    // Whose scan it is comes first: one's own or a stranger's scan is counted as that, not as unsupported.
    ex::ReceiverOptions own = team_receiver();
    own.own_origin = 1;
    ex::DeltaReceiver self(integ, own, kKey), outsider(integ, [] {
        ex::ReceiverOptions o = team_receiver();
        o.team = {2, 3};
        return o;
    }(), kKey);
    EXPECT_EQ(self.receive(packets[0].data(), packets[0].size()), ex::PacketStatus::OwnOrigin);
    EXPECT_EQ(outsider.receive(packets[0].data(), packets[0].size()), ex::PacketStatus::UnknownOrigin);
    ex::DeltaReceiver rx2(integ, team_receiver(), kKey);
    int handled = 0;
    rx2.set_scan_handler([&](std::uint16_t origin, const ex::PlanarScan& got) {
        EXPECT_EQ(origin, 1);
        EXPECT_EQ(got.ranges_m.size(), 181u);
        const auto lidar = crmap::sensors::LidarModel{};
        std::vector<double> pts;
        for (std::size_t n = 0; n < got.ranges_m.size(); ++n) {
            const double a = got.first_angle_rad + double(n) * got.angle_step_rad;
            pts.insert(pts.end(), {got.x_m + got.ranges_m[n] * std::cos(a), got.y_m + got.ranges_m[n] * std::sin(a), 0.0});
        }
        std::size_t skipped = 0;
        integ.integrate(crmap::sensors::lidar_rays(lidar, crmap::PointSpan(pts.data(), pts.size() / 3), {got.x_m, got.y_m, 0.0},
                                                   0.1, &skipped),
                        false);
        ++handled;
    });
    for (int copy = 0; copy < 3; ++copy)
        for (const auto& p : packets) rx2.receive(p.data(), p.size());
    rx2.apply();
    EXPECT_EQ(handled, 1);
    EXPECT_EQ(rx2.stats().scans_applied, 1u);
    EXPECT_EQ(rx2.stats().duplicate, 4u);
    EXPECT_GT(m.num_voxels(), 100u);
    EXPECT_FALSE(sink_called);
    so.payload_bytes = 56;
    ex::DeltaSender small(so, kKey);
    EXPECT_THROW(small.add_scan(scan), crmap::ConfigError);

    // A teammate mapping at another voxel size: the scan (in metres) is integrated with its own model at
    // its own size, the voxel factors (which hold at the sender's size only) are refused.
    crmap::MapOptions coarse_options = map_options();
    coarse_options.voxel_size_m = 2 * map_options().voxel_size_m;
    Map coarse(coarse_options);
    Integrator coarse_integ(coarse);
    ex::DeltaReceiver rx3(coarse_integ, team_receiver(), kKey);
    rx3.set_scan_handler(ex::scan_integrator(coarse_integ, ex::PlanarScanModel{}));
    EXPECT_EQ(rx3.receive(packets[0].data(), packets[0].size()), ex::PacketStatus::Applied);
    EXPECT_EQ(rx3.receive(packets[1].data(), packets[1].size()), ex::PacketStatus::WrongResolution);
    rx3.apply();
    EXPECT_EQ(rx3.stats().scans_applied, 1u);
    // Its map is what integrating the decoded scan at its own size gives.
    Map direct(coarse_options);
    Integrator direct_integ(direct);
    ex::PacketHeader h;
    ex::PlanarScan decoded;
    ASSERT_EQ(ex::decode_scan_packet(packets[0].data(), packets[0].size(), kKey, 8, h, decoded), ex::PacketStatus::Applied);
    ex::integrate_planar_scan(direct_integ, decoded, ex::PlanarScanModel{}, false);
    EXPECT_EQ(coarse.num_voxels(), direct.num_voxels());
    EXPECT_GT(coarse.num_voxels(), 50u);
    EXPECT_TRUE(crmap_test::snapshot(coarse) == crmap_test::snapshot(direct));
}

// Sends each packet over a transport and takes what arrives: every packet must arrive once and be
// applied, and the receiving map must equal the one fed the same packets in process.
void expect_every_packet_crosses(const std::vector<std::vector<std::uint8_t>>& packets,
                                 const std::function<void(const std::vector<std::uint8_t>&)>& send,
                                 const std::function<std::vector<std::vector<std::uint8_t>>(int)>& receive) {
    Map direct(map_options()), over(map_options());
    Integrator id(direct), io(over);
    ex::DeltaReceiver rd(id, team_receiver(), kKey), ro(io, team_receiver(), kKey);
    std::size_t got = 0;
    auto take = [&](int ms) {
        for (const auto& d : receive(ms)) {
            EXPECT_EQ(ro.receive(d.data(), d.size()), ex::PacketStatus::Applied);
            ++got;
        }
    };
    for (const auto& p : packets) {
        rd.receive(p.data(), p.size());
        send(p);
        take(1000);
    }
    take(300);  // late arrivals, and any extra copy (which would be counted)
    EXPECT_EQ(got, packets.size());
    rd.apply();
    ro.apply();
    EXPECT_TRUE(crmap_test::snapshot(over) == crmap_test::snapshot(direct));
}

// Real sockets on loopback: every delta packet of a sweep crosses as one datagram and the receiving
// map equals the one fed the same packets in process.
TEST(Udp, DeltaPacketsCrossLoopbackSocketsIntact) {
    const Robots r = sent_packets(1344, 8);
    ex::UdpSocket tx({"127.0.0.1", 0});
    ex::UdpSocket rx({"127.0.0.1", 0});
    const ex::UdpEndpoint to = rx.local();
    ASSERT_NE(to.port, 0);
    expect_every_packet_crosses(
        r.packets, [&](const std::vector<std::uint8_t>& p) { tx.send_to(p, to); }, [&](int ms) { return rx.receive(ms); });
    EXPECT_TRUE(rx.receive(0).empty());
    // A broadcast to the loopback net reaches a socket bound to any address on that port.
    ex::UdpSocket any({"0.0.0.0", 0});
    ex::UdpSocket btx({"0.0.0.0", 0}, true);
    btx.send_to(r.packets[0], {"127.255.255.255", any.local().port});
    const auto b = any.receive(1000);
    ASSERT_EQ(b.size(), 1u);
    EXPECT_EQ(b[0], r.packets[0]);
    EXPECT_THROW(ex::UdpSocket({"not an address", 0}), crmap::ConfigError);
    EXPECT_THROW(tx.send_to(std::vector<std::uint8_t>(70000), to), crmap::ConfigError);
}

// What a robot's loop written against PacketLink (link.h) gets from a link: every packet sent, each
// once, taken as it arrives.
std::vector<std::vector<std::uint8_t>> carried(ex::PacketLink& tx, ex::PacketLink& rx,
                                               const std::vector<std::vector<std::uint8_t>>& packets) {
    std::vector<std::vector<std::uint8_t>> got;
    for (const auto& p : packets) {
        tx.send(p);
        for (auto& d : rx.receive(1000)) got.push_back(std::move(d));
    }
    for (auto& d : rx.receive(300)) got.push_back(std::move(d));  // late arrivals, and any extra copy
    return got;
}

// One link shape for every transport: the same loop carries a sweep's packets intact over UDP sockets
// and over the simulated channel (DdsLink has the shape too: Dds.* exercises it when built).
TEST(Udp, UdpAndSimulatedLinksShareThePacketLinkShape) {
    static_assert(std::is_base_of<ex::PacketLink, ex::DdsLink>::value, "DdsLink is a PacketLink");
    const Robots r = sent_packets(1344, 8);
    ex::UdpLink rx({"127.0.0.1", 0}, {});
    ex::UdpLink tx({"127.0.0.1", 0}, {{"localhost", rx.socket().local().port}});
    ASSERT_EQ(tx.destinations().size(), 1u);
    EXPECT_EQ(tx.destinations()[0].host, "127.0.0.1");  // names are resolved when the link is made
    EXPECT_EQ(carried(tx, rx, r.packets), r.packets);
    ex::LossyLink sim{ex::ChannelOptions{}};  // no faults, no delay
    EXPECT_EQ(carried(sim, sim, r.packets), r.packets);
    EXPECT_DOUBLE_EQ(sim.time_s(), 1.0 * double(r.packets.size()) + 0.3);  // each wait passed on its clock
    sim.set_time(0.0);  // the clock never goes back
    EXPECT_DOUBLE_EQ(sim.time_s(), 1.0 * double(r.packets.size()) + 0.3);
    EXPECT_THROW(rx.set_max_packets(0), crmap::ConfigError);
    EXPECT_THROW(ex::UdpLink({"127.0.0.1", 0}, {{"no.such.host.invalid", 9}}), crmap::ConfigError);
    // A negative timeout waits for nothing on every link (poll(2) would take it as forever).
    const auto t0 = std::chrono::steady_clock::now();
    EXPECT_TRUE(rx.receive(-5).empty());
    EXPECT_TRUE(sim.receive(-5).empty());
    EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(5));
}

TEST(Udp, MulticastGroupOnLoopback) {
    std::unique_ptr<ex::UdpSocket> member;
    try {
        member = std::make_unique<ex::UdpSocket>(ex::UdpEndpoint{"0.0.0.0", 0}, false, "239.255.42.99", "127.0.0.1");
    } catch (const crmap::IoError& e) {
        GTEST_SKIP() << "no multicast here: " << e.what();
    }
    ex::UdpSocket tx({"127.0.0.1", 0}, false, "", "127.0.0.1");
    try {
        tx.send_to({1, 2, 3}, {"239.255.42.99", member->local().port});
    } catch (const crmap::IoError& e) {
        GTEST_SKIP() << "no multicast route here: " << e.what();
    }
    const auto got = member->receive(1000);
    if (got.empty()) GTEST_SKIP() << "multicast is not looped back on this host";
    EXPECT_EQ(got[0], (std::vector<std::uint8_t>{1, 2, 3}));
}

// The relay in process: datagrams pass unchanged, each destination draws its own faults, bad options
// are refused.
TEST(UdpRelay, ForwardsEveryCopyUnchangedToEveryDestination) {
    ex::UdpSocket tx({"127.0.0.1", 0}), rx1({"127.0.0.1", 0}), rx2({"127.0.0.1", 0});
    ex::RelayOptions ro;
    ro.forward_to = {rx1.local(), rx2.local()};
    ro.faults.repeats = 3;
    ex::UdpRelay relay(ro);
    const std::vector<std::vector<std::uint8_t>> sent = {{1, 2, 3}, {4}, std::vector<std::uint8_t>(1344, 7)};
    for (const auto& d : sent) tx.send_to(d, relay.local());
    for (int i = 0; i < 100 && relay.stats().received < sent.size(); ++i) relay.step(10);
    EXPECT_EQ(relay.stats().received, sent.size());
    EXPECT_EQ(relay.stats().forwarded, 2 * 3 * sent.size());
    for (ex::UdpSocket* rx : {&rx1, &rx2}) {
        auto got = rx->receive(1000);
        for (auto more = rx->receive(100); !more.empty(); more = rx->receive(100)) got.insert(got.end(), more.begin(), more.end());
        ASSERT_EQ(got.size(), 3 * sent.size());
        for (std::size_t k = 0; k < got.size(); ++k) EXPECT_EQ(got[k], sent[k / 3]);
    }
    ASSERT_EQ(relay.stats().links.size(), 2u);
    EXPECT_EQ(relay.stats().links[1].copies, 3 * sent.size());
    ex::RelayOptions none;
    EXPECT_THROW(ex::UdpRelay{none}, crmap::ConfigError);
    ex::RelayOptions port0;
    port0.forward_to = {{"127.0.0.1", 0}};
    EXPECT_THROW(ex::UdpRelay{port0}, crmap::ConfigError);
    ro.faults.loss = 2.0;
    EXPECT_THROW(ex::UdpRelay{ro}, crmap::ConfigError);
}

// The relay's delay queue is bounded in packets and in bytes: with a long delay and a flood, copies
// beyond the bound are dropped and counted, never queued. Destinations are resolved at start: a name
// that does not resolve is refused by the constructor, before any packet.
TEST(UdpRelay, DelayQueueIsBoundedAndBadHostsFailAtStart) {
    ex::UdpSocket tx({"127.0.0.1", 0}), rx({"127.0.0.1", 0});
    const std::vector<std::uint8_t> datagram(100, 3);
    for (const bool by_bytes : {false, true}) {
        ex::RelayOptions ro;
        ro.forward_to = {rx.local()};
        ro.faults.max_delay_s = 30.0;
        ro.faults.seed = 9;
        ro.max_queue_packets = by_bytes ? 1000 : 10;
        ro.max_queue_bytes = by_bytes ? 2550 : std::size_t(1) << 20;
        ex::UdpRelay relay(ro);
        for (int k = 0; k < 50; ++k) tx.send_to(datagram, relay.local());
        for (int i = 0; i < 200 && relay.stats().received < 50; ++i) relay.step(10);
        ASSERT_EQ(relay.stats().received, 50u);
        // 2550 B hold 25 copies of 100 B. Every copy is queued or dropped; a queued one is still held
        // or was forwarded (a delay drawn near 0 of 30 s; rare), which frees its place.
        const std::size_t held = by_bytes ? 25 : 10;
        const auto st = relay.stats();
        EXPECT_LE(relay.pending(), held);
        EXPECT_EQ(relay.pending_bytes(), 100 * relay.pending());
        EXPECT_EQ(st.links[0].queue_dropped + relay.pending() + st.forwarded, 50u);
        EXPECT_GE(st.links[0].queue_dropped, 50 - held - st.forwarded);
    }
    ex::RelayOptions named;
    named.forward_to = {{"localhost", rx.local().port}};
    EXPECT_NO_THROW(ex::UdpRelay{named});
    named.forward_to = {{"no-such-host.invalid", 9}};
    try {
        ex::UdpRelay relay(named);
        ADD_FAILURE() << "an unresolvable destination was accepted";
    } catch (const crmap::ConfigError& e) {
        EXPECT_NE(std::string(e.what()).find("no-such-host.invalid"), std::string::npos) << e.what();
    }
    named.forward_to = {rx.local()};
    named.max_queue_bytes = 0;
    EXPECT_THROW(ex::UdpRelay{named}, crmap::ConfigError);
    // A destination that is the relay's own socket (the same address, or any of this machine's on a
    // socket bound to all of them) would loop every datagram back: refused at start.
    std::uint16_t port = 0;
    {
        ex::UdpSocket probe({"127.0.0.1", 0});
        port = probe.local().port;
    }
    for (const auto& [listen, to] : {std::pair{"127.0.0.1", "127.0.0.1"}, std::pair{"0.0.0.0", "127.0.0.1"},
                                     std::pair{"127.0.0.1", "0.0.0.0"}, std::pair{"0.0.0.0", "255.255.255.255"}}) {
        ex::RelayOptions loop;
        loop.listen = {listen, port};
        loop.broadcast = true;
        loop.forward_to = {rx.local(), {to, port}};
        try {
            ex::UdpRelay relay(loop);
            ADD_FAILURE() << "a relay forwarding to itself was made, listening on " << listen << ", sending to " << to;
        } catch (const crmap::ConfigError& e) {
            EXPECT_NE(std::string(e.what()).find("own listening socket"), std::string::npos) << e.what();
        }
    }
    // A broadcast destination without broadcast allowed: every send would fail; refused at start.
    ex::RelayOptions no_broadcast;
    no_broadcast.listen = {"127.0.0.1", 0};
    no_broadcast.forward_to = {{"255.255.255.255", 9}};
    try {
        ex::UdpRelay relay(no_broadcast);
        ADD_FAILURE() << "a relay to a broadcast address without broadcast allowed was made";
    } catch (const crmap::ConfigError& e) {
        EXPECT_NE(std::string(e.what()).find("broadcast address"), std::string::npos) << e.what();
    }
}

#ifdef CRMAP_CLI_PATH
// Packets from this process cross a `crmap exchange-relay` process with 30 % loss per copy, ×4 repeats,
// duplication and reordering delays, and come back here: about 99 % of them arrive at least once
// (0.3^4 = 0.8 % lose every copy), none is applied twice, and the map equals the one fed each arrived
// packet once in order. `prefix` runs the relay elsewhere (e.g. in another network namespace).
void relay_round_trip(const std::string& prefix, const std::string& relay_host, const std::string& here) {
    const Robots r = sent_packets(250, 6);
    ASSERT_GT(r.packets.size(), 500u);
    ex::UdpSocket tx({here, 0}), rx({here, 0});
    EXPECT_GT(rx.set_receive_buffer(std::size_t(4) << 20), 100000u);
    const std::string command = prefix + CRMAP_CLI_PATH " exchange-relay --listen " + relay_host + ":0 --to " + here + ":" +
                                std::to_string(rx.local().port) +
                                " --loss 0.3 --repeats 4 --duplicate 0.1 --max-delay 0.02 --seed 5 --idle-exit 0.5 --max-time 60";
    FILE* relay = ::popen(command.c_str(), "r");
    ASSERT_NE(relay, nullptr) << command;
    char line[4096] = {};
    ASSERT_NE(std::fgets(line, sizeof line, relay), nullptr) << "the relay printed nothing: " << command;
    const std::string listening(line);
    ASSERT_EQ(listening.rfind("listening ", 0), 0u) << listening;
    const std::uint16_t port = std::uint16_t(std::stoul(listening.substr(listening.rfind(':') + 1)));
    // A thread drains the receiving socket while this one sends, so its buffer never overflows.
    std::atomic<bool> sending{true};
    std::vector<std::vector<std::uint8_t>> received;
    std::thread drain([&] {
        for (;;) {
            const bool last = !sending;
            const auto got = rx.receive(last ? 300 : 20);
            received.insert(received.end(), got.begin(), got.end());
            if (last && got.empty()) return;
        }
    });
    for (std::size_t k = 0; k < r.packets.size(); ++k) {
        tx.send_to(r.packets[k], {relay_host, port});
        if (k % 8 == 7) std::this_thread::sleep_for(std::chrono::microseconds(200));  // nor the relay's
    }
    std::string tail;
    while (std::fgets(line, sizeof line, relay) != nullptr) tail += line;  // until the relay idles out
    EXPECT_EQ(::pclose(relay), 0) << tail;
    sending = false;
    drain.join();
    Map over_relay(map_options());
    Integrator iu(over_relay);
    ex::DeltaReceiver ru(iu, team_receiver(), kKey);
    std::set<std::size_t> arrived;  // indices of the packets that arrived at least once
    const std::size_t copies = received.size();
    for (const auto& d : received) {
        const auto status = ru.receive(d.data(), d.size());
        EXPECT_TRUE(status == ex::PacketStatus::Applied || status == ex::PacketStatus::Duplicate) << int(status);
        const auto it = std::find(r.packets.begin(), r.packets.end(), d);
        if (it == r.packets.end())
            ADD_FAILURE() << "a datagram came back changed";
        else
            arrived.insert(std::size_t(it - r.packets.begin()));
    }
    ru.apply();
    const auto stats = nlohmann::json::parse(tail);
    EXPECT_EQ(stats["received"].get<std::size_t>(), r.packets.size());
    // Every copy the relay forwarded arrives, but for the few a loaded machine's socket buffer may drop.
    EXPECT_LE(copies, stats["forwarded"].get<std::size_t>());
    EXPECT_GE(double(copies), 0.99 * stats["forwarded"].get<double>());
    EXPECT_GT(stats["links"][0]["lost"].get<std::size_t>(), 0u);
    EXPECT_EQ(stats["links"][0]["queue_dropped"].get<std::size_t>(), 0u);  // 20 ms delays stay far below the queue bound
    const double delivered = double(arrived.size()) / double(r.packets.size());
    std::printf("relay %s: %zu of %zu packets arrived (%.2f %%) in %zu copies\n", prefix.empty() ? "on loopback" : prefix.c_str(),
                arrived.size(), r.packets.size(), 100.0 * delivered, copies);
    EXPECT_GE(delivered, 0.97);  // expected 0.992; 0.97 is 8 binomial sigmas below for ~1,100 packets
    EXPECT_EQ(ru.stats().applied, arrived.size());
    EXPECT_EQ(ru.stats().duplicate, copies - arrived.size());
    Map once(map_options());
    Integrator io(once);
    ex::DeltaReceiver ro(io, team_receiver(), kKey);
    for (const std::size_t k : arrived) ro.receive(r.packets[k].data(), r.packets[k].size());
    ro.apply();
    EXPECT_TRUE(crmap_test::snapshot(over_relay) == crmap_test::snapshot(once));
}

TEST(UdpRelay, PacketsThroughARelayProcessArriveOnceDespiteLossAndDuplication) {
    relay_round_trip("", "127.0.0.1", "127.0.0.1");
}

// The same across network namespaces: the relay runs in its own namespace, joined to this one by a
// veth pair. Needs root (CAP_NET_ADMIN) and `ip`; skipped where either is missing.
TEST(UdpRelay, PacketsCrossNetworkNamespacesThroughTheRelay) {
    if (::geteuid() != 0) GTEST_SKIP() << "network namespaces need root";
    const std::string id = std::to_string(::getpid() % 100000);
    const std::string ns = "crmap-" + id, a = "crm" + id + "a", b = "crm" + id + "b";
    const std::string net = "10.213." + std::to_string(::getpid() % 250) + ".";
    struct Cleanup {
        std::string ns, a;
        ~Cleanup() {
            (void)std::system(("ip link del " + a + " >/dev/null 2>&1").c_str());
            (void)std::system(("ip netns del " + ns + " >/dev/null 2>&1").c_str());
        }
    } cleanup{ns, a};
    const std::string setup = "ip netns add " + ns + " && ip link add " + a + " type veth peer name " + b + " && ip link set " + b +
                              " netns " + ns + " && ip addr add " + net + "1/30 dev " + a + " && ip link set " + a + " up && ip netns exec " +
                              ns + " ip addr add " + net + "2/30 dev " + b + " && ip netns exec " + ns + " ip link set " + b +
                              " up && ip netns exec " + ns + " ip link set lo up";
    if (std::system((setup + " >/dev/null 2>&1").c_str()) != 0) GTEST_SKIP() << "could not make a network namespace: " << setup;
    relay_round_trip("ip netns exec " + ns + " ", net + "2", net + "1");
}
#endif

// DDS: two participants in one process on rt/<ns>/map_delta with the ROS 2 type name; every packet of
// a sweep arrives at the other participant (best effort, but nothing is lost within one host here) and
// the receiving map equals the one fed in process; a link never hears itself.
TEST(Dds, TwoParticipantsExchangeDeltaPacketsOnTheRos2Topic) {
    if (!ex::dds_available()) {
        EXPECT_THROW(ex::DdsLink("crmap_test"), crmap::BackendError);
        GTEST_SKIP() << "this build has no Cyclone DDS";
    }
    ex::DdsLink a("crmap_test"), b("crmap_test");
    EXPECT_EQ(a.topic(), "rt/crmap_test/map_delta");
    EXPECT_EQ(a.type_name(), "crmap_msgs::msg::dds_::MapDelta_");
    const Robots r = sent_packets(1344, 8);
    // Discovery between the participants takes a moment: probe until a sample crosses.
    bool connected = false;
    for (int attempt = 0; attempt < 100 && !connected; ++attempt) {
        a.send({0xff});
        connected = !b.receive(50).empty();
    }
    ASSERT_TRUE(connected) << "no DDS sample crossed between two participants in 5 s";
    while (!b.receive(100).empty()) {
    }
    expect_every_packet_crosses(
        r.packets, [&](const std::vector<std::uint8_t>& p) { a.send(p); }, [&](int ms) { return b.receive(ms); });
    EXPECT_TRUE(a.receive(100).empty());  // its own samples are ignored
    EXPECT_THROW(ex::DdsLink("bad name!"), crmap::ConfigError);
}

}  // namespace
