// A robot's scan policy and receive glue (crmap/exchange/policy.h), against independent truth: the
// sizes it compares are the encoder's and a fresh sender's, each scan goes to the sender exactly one
// way, a scan received as a packet integrates as the decoded scan does locally (and never reaches the
// factor sink), and a batch off a link is applied once however often it arrived.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <vector>

#include "crmap/errors.h"
#include "crmap/exchange/channel.h"
#include "crmap/exchange/policy.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "test_support.h"

namespace {

using crmap::AppliedFactor;
using crmap::Integrator;
using crmap::Map;
namespace ex = crmap::exchange;

const ex::TeamKey kKey = ex::team_key_from_passphrase("crmap policy test team");

crmap::MapOptions map_options() {
    crmap::MapOptions mo;
    mo.voxel_size_m = 0.1;
    mo.prior_mean = 0.1;
    return mo;
}

ex::SenderOptions sender_options(std::size_t payload_bytes) {
    ex::SenderOptions so;
    so.origin = 1;
    so.voxel_size_m = 0.1;
    so.codec.code_bits = 6;
    so.tag_bytes = 4;
    so.payload_bytes = payload_bytes;
    return so;
}

ex::ReceiverOptions receiver_options() {
    ex::ReceiverOptions ro;
    ro.own_origin = 2;
    ro.team = {1, 2};
    ro.tag_bytes = 4;
    return ro;
}

// 181 beams over a half turn from (0.3, -0.2) heading along +y, inside the square room |x|, |y| ≤ 4:
// the range of a beam at world angle a from the centre is 4 / max(|cos a|, |sin a|), near enough
// from a point 0.36 m off it (every range is well inside the 20 m model range).
ex::PlanarScan room_scan() {
    ex::PlanarScan s;
    s.x_m = 0.3, s.y_m = -0.2, s.theta_rad = M_PI / 2;
    s.first_angle_rad = -M_PI / 2, s.angle_step_rad = M_PI / 180;
    for (int n = 0; n < 181; ++n) {
        const double a = s.theta_rad + s.first_angle_rad + n * s.angle_step_rad;
        s.ranges_m.push_back(4.0 / std::max(std::fabs(std::cos(a)), std::fabs(std::sin(a))));
    }
    return s;
}

ex::PlanarScanModel lidar_model() {
    ex::PlanarScanModel m;
    m.lidar.sigma_m = 0.03;
    m.lidar.max_range_m = 20.0;
    return m;
}

// The factors a robot's own integration of the scan produces (what its factor sink receives).
std::vector<AppliedFactor> own_factors(const ex::PlanarScan& scan) {
    Map map(map_options());
    Integrator integ(map);
    std::vector<AppliedFactor> factors;
    integ.set_factor_sink([&](const AppliedFactor* f, std::size_t n) { factors.insert(factors.end(), f, f + n); });
    ex::integrate_planar_scan(integ, scan, lidar_model(), true);
    return factors;
}

// The bytes of the packets a fresh sender of these options emits for these factors alone.
std::size_t fresh_sender_bytes(const ex::SenderOptions& so, const std::vector<AppliedFactor>& factors) {
    ex::DeltaSender s(so, kKey);
    s.add(factors.data(), factors.size(), 0.0);
    std::size_t bytes = 0;
    for (const auto& p : s.poll(0.0)) bytes += p.size();
    EXPECT_EQ(s.pending_factors(), 0u);
    return bytes;
}

std::size_t encoded_scan_bytes(const ex::SenderOptions& so, const ex::PlanarScan& scan) {
    ex::PacketHeader h;  // sizes do not depend on the header's values
    h.origin = so.origin;
    h.resolution_tag = ex::resolution_tag(so.voxel_size_m);
    return ex::encode_scan_packet(h, scan, kKey, so.tag_bytes).size();
}

TEST(ExchangePolicy, AutoSendsTheScanPacketWhenItIsSmallerAndItsSizesAreTheEncoders) {
    const ex::PlanarScan scan = room_scan();
    const auto factors = own_factors(scan);
    ASSERT_GT(factors.size(), 1000u);
    const auto so = sender_options(250);
    ex::DeltaSender sender(so, kKey);
    const ex::ScanChoice choice = ex::send_own_scan(sender, &scan, factors.data(), factors.size(), 0.0);
    EXPECT_EQ(choice.scan_packet_bytes, encoded_scan_bytes(so, scan));
    EXPECT_EQ(choice.voxel_packet_bytes, fresh_sender_bytes(so, factors));
    EXPECT_TRUE(choice.scan_packet_fits);
    ASSERT_LT(choice.scan_packet_bytes, choice.voxel_packet_bytes);  // ~200 B against kilobytes of factors
    EXPECT_TRUE(choice.as_scan_packet());
    // Queued as the scan only: its factors were not added as well.
    EXPECT_EQ(sender.pending_factors(), 0u);
    EXPECT_EQ(sender.stats().factors_added, 0u);
    const auto packets = sender.poll(0.0);
    ASSERT_EQ(packets.size(), 1u);
    EXPECT_TRUE(ex::is_scan_packet(packets[0].data(), packets[0].size()));
    EXPECT_EQ(packets[0].size(), choice.scan_packet_bytes);
}

TEST(ExchangePolicy, AutoSendsTheFactorsWhenTheyAreSmaller) {
    const ex::PlanarScan scan = room_scan();
    const std::vector<AppliedFactor> factors = {{{5, 5, 0}, {0.5f, 0.5f}}, {{6, 5, 0}, {0.5f, 0.5f}}};
    const auto so = sender_options(250);
    ex::DeltaSender sender(so, kKey);
    const ex::ScanChoice choice = ex::send_own_scan(sender, &scan, factors.data(), factors.size(), 3.0);
    EXPECT_EQ(choice.voxel_packet_bytes, fresh_sender_bytes(so, factors));
    ASSERT_LT(choice.voxel_packet_bytes, choice.scan_packet_bytes);
    EXPECT_FALSE(choice.as_scan_packet());
    EXPECT_EQ(sender.pending_factors(), 2u);
    const auto packets = sender.poll(3.0);
    ASSERT_EQ(packets.size(), 1u);
    EXPECT_FALSE(ex::is_scan_packet(packets[0].data(), packets[0].size()));
    EXPECT_EQ(packets[0].size(), choice.voxel_packet_bytes);
    EXPECT_EQ(sender.stats().scans_sent, 0u);
}

TEST(ExchangePolicy, ModesPayloadsAndScansWithoutAPlanarForm) {
    const ex::PlanarScan scan = room_scan();
    const std::vector<AppliedFactor> one = {{{5, 5, 0}, {0.5f, 0.5f}}};
    const ex::ScanPolicyOptions scan_mode{ex::ScanMode::Scan}, voxel_mode{ex::ScanMode::Voxel};
    // Scan mode: the scan packet whenever it fits, however few the factors; the factors are not sized.
    ex::DeltaSender roomy(sender_options(250), kKey);
    const auto s = ex::choose_scan_encoding(roomy, &scan, one.data(), one.size(), scan_mode);
    EXPECT_TRUE(s.as_scan_packet());
    EXPECT_EQ(s.voxel_packet_bytes, 0u);
    EXPECT_EQ(roomy.pending_factors(), 0u);  // choose queues nothing
    EXPECT_EQ(roomy.poll(0.0).size(), 0u);
    // A scan packet larger than the payload travels as factors in every mode.
    const auto small_options = sender_options(56);
    ASSERT_GT(encoded_scan_bytes(small_options, scan), 56u);
    ex::DeltaSender small(small_options, kKey);
    for (const auto mode : {ex::ScanMode::Scan, ex::ScanMode::Auto}) {
        const auto c = ex::choose_scan_encoding(small, &scan, one.data(), one.size(), ex::ScanPolicyOptions{mode});
        EXPECT_FALSE(c.as_scan_packet());
        EXPECT_FALSE(c.scan_packet_fits);
        EXPECT_EQ(c.scan_packet_bytes, encoded_scan_bytes(small_options, scan));
    }
    // Unbounded packets (payload 0): every scan packet fits.
    ex::DeltaSender unbounded(sender_options(0), kKey);
    EXPECT_TRUE(ex::choose_scan_encoding(unbounded, &scan, one.data(), one.size(), scan_mode).as_scan_packet());
    // Voxel mode, and a scan with no planar form (a 3-D cloud): factors, nothing sized.
    for (const ex::PlanarScan* planar : {&scan, static_cast<const ex::PlanarScan*>(nullptr)}) {
        const auto c = ex::choose_scan_encoding(roomy, planar, one.data(), one.size(), planar ? voxel_mode : scan_mode);
        EXPECT_FALSE(c.as_scan_packet());
        EXPECT_EQ(c.scan_packet_bytes, 0u);
        EXPECT_EQ(c.voxel_packet_bytes, 0u);
    }
    // A scan with no scan packet is refused, and nothing is queued.
    ex::PlanarScan bad = scan;
    bad.ranges_m[3] = 1000.0;
    EXPECT_THROW(ex::send_own_scan(roomy, &bad, one.data(), one.size(), 0.0), crmap::ConfigError);
    EXPECT_EQ(roomy.pending_factors(), 0u);
    EXPECT_EQ(roomy.poll(0.0).size(), 0u);
}

TEST(ExchangePolicy, PlanarScanPointsFollowTheBeamGeometry) {
    ex::PlanarScan s;
    s.x_m = 1.0, s.y_m = 2.0, s.theta_rad = M_PI / 2;
    s.first_angle_rad = -M_PI / 2, s.angle_step_rad = M_PI / 2;
    s.ranges_m = {1.0, 2.0, 100.0};
    const auto p = ex::planar_scan_points_world(s, 50.0, 20.0);
    const std::vector<double> expected = {2.0, 2.0, 0.0, 1.0, 4.0, 0.0};  // the two returns
    ASSERT_EQ(p.size(), expected.size() + 3);
    for (std::size_t n = 0; n < expected.size(); ++n) EXPECT_NEAR(p[n], expected[n], 1e-12) << n;
    // The last a no-return: along its beam (−x from (1, 2)), strictly beyond the 20 m max range (at it,
    // rounding can put the recomputed range below it and make a return of it), and within 1 cm of it
    // (less than a voxel) so that the point stays where a viewer expects the beam's end.
    EXPECT_NEAR(p[7], 2.0, 1e-12);
    EXPECT_EQ(p[8], 0.0);
    EXPECT_GT(1.0 - p[6], 20.0);
    EXPECT_LT(1.0 - p[6], 20.01);
    ex::PlanarScanModel model;
    model.lidar.max_range_m = 20.0;
    model.no_return_at_m = 50.0;
    const auto rays = ex::planar_scan_rays(s, model, 0.1);
    ASSERT_EQ(rays.size(), 3u);
    EXPECT_EQ(rays[2].model.kind, CRM_RAY_NO_RETURN);
    EXPECT_NE(rays[0].model.kind, CRM_RAY_NO_RETURN);
}

TEST(ExchangePolicy, AReceivedScanIntegratesAsTheDecodedScanDoesLocally) {
    const ex::PlanarScan scan = room_scan();
    ex::DeltaSender sender(sender_options(250), kKey);
    sender.add_scan(scan);
    const auto packets = sender.poll(0.0);
    ASSERT_EQ(packets.size(), 1u);
    // What a receiver gets: the scan on the packet's grid.
    ex::PacketHeader header;
    ex::PlanarScan decoded;
    ASSERT_EQ(ex::decode_scan_packet(packets[0].data(), packets[0].size(), kKey, 4, header, decoded), ex::PacketStatus::Applied);

    Map remote(map_options());
    Integrator ri(remote);
    bool sink_called = false;
    ri.set_factor_sink([&](const AppliedFactor*, std::size_t) { sink_called = true; });
    ex::DeltaReceiver rx(ri, receiver_options(), kKey);
    rx.set_scan_handler(ex::scan_integrator(ri, lidar_model()));
    const ex::ReceiveReport report = ex::receive_and_apply(rx, packets);
    EXPECT_EQ(report.packets, 1u);
    EXPECT_EQ(report.accepted, 1u);
    EXPECT_EQ(report.refused, 0u);
    ASSERT_EQ(report.applied.size(), 1u);
    EXPECT_EQ(report.applied[0].origin, 1);
    EXPECT_EQ(rx.stats().scans_applied, 1u);
    EXPECT_FALSE(sink_called);  // received evidence is never sent on as one's own

    Map local(map_options());
    Integrator li(local);
    ex::integrate_planar_scan(li, decoded, lidar_model(), true);
    EXPECT_GT(local.num_voxels(), 1000u);
    EXPECT_TRUE(crmap_test::snapshot(remote) == crmap_test::snapshot(local));

    // Again, with the rays given by a callback (a robot with its own conversion): the same map.
    Map custom(map_options());
    Integrator ci(custom);
    ex::DeltaReceiver crx(ci, receiver_options(), kKey);
    int calls = 0;
    crx.set_scan_handler(ex::scan_integrator(ci, [&](std::uint16_t origin, const ex::PlanarScan& got) {
        EXPECT_EQ(origin, 1);
        ++calls;
        return ex::planar_scan_rays(got, lidar_model(), 0.1);
    }));
    ex::receive_and_apply(crx, packets);
    EXPECT_EQ(calls, 1);
    EXPECT_TRUE(crmap_test::snapshot(custom) == crmap_test::snapshot(local));
}

TEST(ExchangePolicy, ABatchOffALinkIsAppliedOnceHoweverOftenItArrives) {
    const ex::PlanarScan scan = room_scan();
    const auto factors = own_factors(scan);
    ex::DeltaSender sender(sender_options(250), kKey);
    sender.add(factors.data(), factors.size(), 0.0);
    const auto packets = sender.poll(0.0);
    ASSERT_GT(packets.size(), 5u);

    // The truth: each packet received once, applied once.
    Map once(map_options());
    Integrator oi(once);
    ex::DeltaReceiver orx(oi, receiver_options(), kKey);
    for (const auto& p : packets) ASSERT_EQ(orx.receive(p.data(), p.size()), ex::PacketStatus::Applied);
    orx.apply();

    // Three copies of each over a simulated link with delays; one batch when they are all due.
    ex::ChannelOptions co;
    co.repeats = 3;
    co.max_delay_s = 0.5;
    co.seed = 9;
    ex::LossyLink link(co);
    link.set_time(10.0);
    for (const auto& p : packets) link.send(p);
    Map map(map_options());
    Integrator integ(map);
    ex::DeltaReceiver rx(integ, receiver_options(), kKey);
    const ex::ReceiveReport report = ex::receive_and_apply(rx, link, 500);  // 0.5 s of simulated time
    EXPECT_DOUBLE_EQ(link.time_s(), 10.5);
    EXPECT_EQ(link.channel().pending(), 0u);
    EXPECT_EQ(report.packets, 3 * packets.size());
    EXPECT_EQ(report.accepted, packets.size());
    EXPECT_EQ(report.refused, 2 * packets.size());
    EXPECT_EQ(rx.stats().duplicate, 2 * packets.size());
    EXPECT_EQ(report.applied.size(), packets.size());
    // Every factor the sender sent reached the map, once.
    EXPECT_EQ(report.integration.voxel_updates + report.integration.updates_skipped, sender.stats().factors_sent);
    EXPECT_TRUE(crmap_test::snapshot(map) == crmap_test::snapshot(once));
    // Nothing more arrives, and nothing is applied twice.
    const ex::ReceiveReport again = ex::receive_and_apply(rx, link, 0);
    EXPECT_EQ(again.packets, 0u);
    EXPECT_TRUE(again.applied.empty());
    EXPECT_TRUE(crmap_test::snapshot(map) == crmap_test::snapshot(once));
}

}  // namespace
