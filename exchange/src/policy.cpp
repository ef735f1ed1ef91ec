// A robot's scan policy and receive glue (policy.h).
#include "crmap/exchange/policy.h"

#include <cmath>
#include <utility>

#include "crmap/geometry.h"

namespace crmap {
namespace exchange {

ScanChoice choose_scan_encoding(const DeltaSender& sender, const PlanarScan* scan, const AppliedFactor* factors,
                                std::size_t count, const ScanPolicyOptions& options) {
    ScanChoice choice;
    if (scan == nullptr || options.mode == ScanMode::Voxel) return choice;
    choice.scan_packet_bytes = sender.scan_packet_bytes(*scan);
    const std::size_t payload = sender.options().payload_bytes;
    choice.scan_packet_fits = payload == 0 || choice.scan_packet_bytes <= payload;
    if (!choice.scan_packet_fits) return choice;
    if (options.mode == ScanMode::Auto) {
        choice.voxel_packet_bytes = sender.voxel_packet_bytes(factors, count);
        if (!(choice.scan_packet_bytes < choice.voxel_packet_bytes)) return choice;
    }
    choice.encoding = ScanEncoding::ScanPacket;
    return choice;
}

ScanChoice send_own_scan(DeltaSender& sender, const PlanarScan* scan, const AppliedFactor* factors, std::size_t count,
                         double now_s, const ScanPolicyOptions& options) {
    const ScanChoice choice = choose_scan_encoding(sender, scan, factors, count, options);
    if (choice.as_scan_packet())
        sender.add_scan(*scan);
    else
        sender.add(factors, count, now_s);
    return choice;
}

DeltaReceiver::ScanHandler scan_integrator(Integrator& integrator, ScanRays rays) {
    return [&integrator, rays = std::move(rays)](std::uint16_t origin, const PlanarScan& scan) {
        integrator.integrate(rays(origin, scan), false);
    };
}

std::vector<double> planar_scan_points_world(const PlanarScan& scan, double no_return_at_m, double max_range_m) {
    return sensors::planar_scan_points_world(scan.x_m, scan.y_m, scan.theta_rad, scan.first_angle_rad, scan.angle_step_rad,
                                             scan.ranges_m, no_return_at_m, max_range_m);
}

std::vector<RayInput> planar_scan_rays(const PlanarScan& scan, const PlanarScanModel& model, double voxel_size_m) {
    const std::vector<double> points = planar_scan_points_world(scan, model.no_return_at_m, model.lidar.max_range_m);
    std::size_t skipped = 0;
    return sensors::lidar_rays(model.lidar, PointSpan(points.data(), points.size() / 3), Vec3{scan.x_m, scan.y_m, 0.0},
                               voxel_size_m, &skipped);
}

IntegrationStats integrate_planar_scan(Integrator& integrator, const PlanarScan& scan, const PlanarScanModel& model,
                                       bool report_to_sink) {
    return integrator.integrate(planar_scan_rays(scan, model, integrator.map().voxel_size_m()), report_to_sink);
}

DeltaReceiver::ScanHandler scan_integrator(Integrator& integrator, const PlanarScanModel& model) {
    return scan_integrator(integrator, [&integrator, model](std::uint16_t, const PlanarScan& scan) {
        return planar_scan_rays(scan, model, integrator.map().voxel_size_m());
    });
}

ReceiveReport receive_and_apply(DeltaReceiver& receiver, const std::vector<std::vector<std::uint8_t>>& packets) {
    ReceiveReport report;
    bool staged = false;  // packets staged since the last apply()
    auto apply = [&] {
        report.integration += receiver.apply();
        const auto& applied = receiver.last_applied();
        report.applied.insert(report.applied.end(), applied.begin(), applied.end());
        staged = false;
    };
    for (const auto& packet : packets) {
        ++report.packets;
        PacketStatus s = receiver.receive(packet.data(), packet.size());
        // More than the receiver stages at once: apply what is staged, then once more. A packet that is
        // refused with nothing staged is larger than the cap, and always refused.
        if (s == PacketStatus::Overloaded && staged) {
            apply();
            s = receiver.receive(packet.data(), packet.size());
        }
        if (s == PacketStatus::Applied) {
            ++report.accepted;
            staged = true;
        } else {
            ++report.refused;
        }
    }
    apply();
    return report;
}

ReceiveReport receive_and_apply(DeltaReceiver& receiver, PacketLink& link, int timeout_ms) {
    return receive_and_apply(receiver, link.receive(timeout_ms));
}

}  // namespace exchange
}  // namespace crmap
