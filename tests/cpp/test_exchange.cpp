// Map deltas (issue 6): factor codes against their definition, packets (round trip, every corruption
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
#include <functional>
#include <map>
#include <random>
#include <set>
#include <string>
#include <thread>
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
// Malformed.
TEST(ScanPacket, HugeRangeStepIsMalformed) {
    std::vector<std::uint8_t> body = {0x01, 0x10, 0x03, 0x00, 0x11, 0x00, 0x00, 0x00, 0xe8, 0x03, 0x00, 0x00, 0x00, 0x69, 0x6e, 0x74, 0x38, 0xf5, 0x01, 0xd1, 0xf1, 0x12, 0x72, 0x1f, 0xca, 0xdb, 0x6d, 0xb6, 0xdb, 0x6d, 0xb6, 0xdb, 0x6d, 0xb6, 0xdb, 0x9d, 0xb6, 0xdb, 0x6d, 0xb6, 0x2c, 0x1b, 0x46, 0x63, 0x13, 0x72, 0xa2, 0x31, 0x6d, 0x2c, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xdb, 0x6d, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xdb, 0x6d, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x00, 0xd8};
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
        ASSERT_TRUE(s == ex::PacketStatus::Applied || s == ex::PacketStatus::Malformed ||
                    (s == ex::PacketStatus::BadTag && b.size() < 15));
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

ex::ReceiverOptions team_receiver() {
    ex::ReceiverOptions ro;
    ro.own_origin = 2;
    ro.team = {1, 2, 3};
    return ro;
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
    double max_d = 0.0;
    for (std::size_t k = 0; k < se.mean.size(); ++k) max_d = std::max(max_d, std::fabs(double(se.mean[k]) - so.mean[k]));
    EXPECT_LT(max_d, 1e-4);  // float32 products in another order: rounding, amplified by renormalisation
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

// Quantised factors against exact double products (exchange.md anchors: after 100 factors, 6 bits
// mean |Δ mean| ≤ 3e-3, max ≤ 1.5e-2): 100-factor runs of real K1 factors applied to the prior.
TEST(DeltaExchange, QuantisedFactorsStayCloseToExactProducts) {
    Map a(map_options());
    const auto f = recorded_factors(a, Backend::Cpu, 2);
    const int n_levels = 50;
    const std::vector<float>& prior = a.prior_belief();
    auto mean_after = [&](std::size_t begin, const ex::FactorCodec* codec) {
        std::vector<double> p(prior.begin(), prior.end());
        for (std::size_t n = begin; n < begin + 100; ++n) {
            const crm_factor g = codec ? codec->decode(codec->encode(f[n].factor)) : f[n].factor;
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
    for (int bits : {6, 8}) {
        const ex::FactorCodec codec(ex::CodecOptions{bits, 8.0});
        double sum = 0.0, worst = 0.0;
        int runs = 0;
        for (std::size_t begin = 0; begin + 100 <= f.size() && runs < 400; begin += f.size() / 400, ++runs) {
            const double d = std::fabs(mean_after(begin, &codec) - mean_after(begin, nullptr));
            sum += d;
            worst = std::max(worst, d);
        }
        std::printf("codes of %d bits: mean |d mean| %.2e, max %.2e over %d runs of 100 factors\n", bits, sum / runs, worst, runs);
        EXPECT_LE(sum / runs, bits == 6 ? 3e-3 : 1e-3);
        EXPECT_LE(worst, bits == 6 ? 1.5e-2 : 3e-3);
    }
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
