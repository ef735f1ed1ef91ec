// What a robot that shares its map does around the sender and the receiver (docs/exchange.md, scan
// mode): for each scan of its own, whether the scan travels as one scan packet or as the voxel factors
// its integration produced (never both: factors are not idempotent, and the receiver would count the
// scan twice); and with what arrives, how packets are taken into its map (delta packets' factors
// applied, scan packets integrated with its own sensor model, neither ever reaching its factor sink,
// so received evidence is never sent on as its own).
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <limits>
#include <vector>

#include "crmap/exchange/link.h"
#include "crmap/exchange/packet.h"
#include "crmap/exchange/receiver.h"
#include "crmap/exchange/sender.h"
#include "crmap/integrator.h"
#include "crmap/sensors/lidar.h"

namespace crmap {
namespace exchange {

// ---------------------------------------------------------------------------------------------------
// Sending one's own scans

/// How a robot sends each of its own scans.
enum class ScanMode {
    Voxel,  ///< always as voxel factors
    Scan,   ///< as a scan packet whenever it fits the sender's payload_bytes, else as voxel factors
    Auto,   ///< as a scan packet when it fits and takes fewer bytes than the scan's voxel packets
};

/// The scan policy's settings.
struct ScanPolicyOptions {
    ScanMode mode = ScanMode::Auto;
};

/// How one scan travels.
enum class ScanEncoding {
    VoxelFactors,  ///< the factors its integration produced, through DeltaSender::add
    ScanPacket,    ///< the scan and its pose in one packet, through DeltaSender::add_scan
};

/// The policy's choice for one scan, with the sizes it compared.
struct ScanChoice {
    ScanEncoding encoding = ScanEncoding::VoxelFactors;
    /// Bytes of the scan's packet (DeltaSender::scan_packet_bytes); 0 when no planar scan was offered
    /// or the mode is Voxel.
    std::size_t scan_packet_bytes = 0;
    /// Bytes the scan's factors alone take in the sender's packets (DeltaSender::voxel_packet_bytes);
    /// 0 unless the choice needed them (Auto, with a scan packet that fits).
    std::size_t voxel_packet_bytes = 0;
    /// Whether the scan packet fits the sender's payload_bytes (false when none was sized).
    bool scan_packet_fits = false;

    bool as_scan_packet() const { return encoding == ScanEncoding::ScanPacket; }
};

/// Chooses how one scan travels, queuing nothing. `scan` is its planar form, or null when it has none
/// (a 3-D cloud): then, as in Voxel mode, its factors. `factors` are the factors its integration
/// produced (Integrator::set_factor_sink, e.g. collected over one integrate() call). Throws
/// ConfigError for a scan that has no scan packet (encode_scan_packet) or a factor the sender refuses.
ScanChoice choose_scan_encoding(const DeltaSender& sender, const PlanarScan* scan, const AppliedFactor* factors,
                                std::size_t count, const ScanPolicyOptions& options = ScanPolicyOptions{});

/// Chooses as choose_scan_encoding does, then queues the scan: DeltaSender::add_scan(*scan) for a scan
/// packet, else DeltaSender::add(factors, count, now_s). Returns the choice; throws as those do,
/// queuing nothing then.
ScanChoice send_own_scan(DeltaSender& sender, const PlanarScan* scan, const AppliedFactor* factors, std::size_t count,
                         double now_s, const ScanPolicyOptions& options = ScanPolicyOptions{});

// ---------------------------------------------------------------------------------------------------
// Taking teammates' packets into the map

/// The rays a teammate's scan gives with this robot's own sensor model (world frame).
using ScanRays = std::function<std::vector<RayInput>(std::uint16_t origin, const PlanarScan& scan)>;

/// A scan handler (DeltaReceiver::set_scan_handler) that integrates each received scan's rays through
/// Integrator::integrate(rays, false): into the map, never into the factor sink. `integrator` must
/// outlive the handler.
DeltaReceiver::ScanHandler scan_integrator(Integrator& integrator, ScanRays rays);

/// The sensor model a received planar scan is integrated with: this robot's own LiDAR model, and the
/// range a no-return reads as.
struct PlanarScanModel {
    sensors::LidarModel lidar;
    /// Ranges at or beyond this are no-returns: placed just beyond lidar.max_range_m along their beam, so the
    /// model carves the beam without a return (e.g. 81.0 for the CARMEN logs' 81.83 m readings). The
    /// default, +∞: every range is a return.
    double no_return_at_m = std::numeric_limits<double>::infinity();
};

/// The beams of a planar scan as world points in the plane z = 0 (x, y, z per beam): beam n at angle
/// theta_rad + first_angle_rad + n·angle_step_rad from (x_m, y_m), at its range, or just beyond max_range_m
/// (a no-return, sensors::planar_scan_points_world) when its range is at or beyond no_return_at_m.
std::vector<double> planar_scan_points_world(const PlanarScan& scan, double no_return_at_m, double max_range_m);

/// The rays of a planar scan under a model (sensors::lidar_rays of planar_scan_points_world from the
/// scan's position). Throws ConfigError for an invalid model, as lidar_rays does.
std::vector<RayInput> planar_scan_rays(const PlanarScan& scan, const PlanarScanModel& model, double voxel_size_m);

/// Integrates a planar scan into the integrator's map with a model; `report_to_sink` false for a
/// teammate's scan (Integrator::integrate). Receiving a scan packet through scan_integrator(integrator,
/// model) gives the map this gives for the scan the packet decodes to (decode_scan_packet: the scan on
/// the packet's grid).
IntegrationStats integrate_planar_scan(Integrator& integrator, const PlanarScan& scan, const PlanarScanModel& model,
                                       bool report_to_sink);

/// scan_integrator with planar_scan_rays under `model` at the map's voxel size.
DeltaReceiver::ScanHandler scan_integrator(Integrator& integrator, const PlanarScanModel& model);

/// What receive_and_apply did with a batch of packets.
struct ReceiveReport {
    std::size_t packets = 0;   ///< handed in
    std::size_t accepted = 0;  ///< staged by DeltaReceiver::receive (PacketStatus::Applied)
    std::size_t refused = 0;   ///< any other status (ReceiverStats counts them by status)
    /// What DeltaReceiver::apply did to the map (delta packets' factors; scans go through the handler).
    IntegrationStats integration;
    /// The packets applied (DeltaReceiver::last_applied): the accepted ones, and any staged before.
    std::vector<PacketId> applied;
};

/// Hands every packet to the receiver in order (DeltaReceiver::receive, which never throws for bad
/// input), then applies everything staged (DeltaReceiver::apply, which throws as it says: the applies
/// before stay done, the packets not yet handed over are not received). A packet refused as Overloaded
/// while others are staged (more evidence than the receiver stages at once: a dense frame's, or a
/// backlog) is handed over again after applying them; one larger than the cap by itself stays refused.
ReceiveReport receive_and_apply(DeltaReceiver& receiver, const std::vector<std::vector<std::uint8_t>>& packets);

/// receive_and_apply of what the link delivers within timeout_ms (PacketLink::receive).
ReceiveReport receive_and_apply(DeltaReceiver& receiver, PacketLink& link, int timeout_ms);

}  // namespace exchange
}  // namespace crmap
