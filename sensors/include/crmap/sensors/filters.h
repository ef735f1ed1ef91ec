// Filters for spurious LiDAR returns, applied to a scan before integration (opt-in).
#pragma once

#include <vector>

#include "crmap/geometry.h"

namespace crmap {
namespace sensors {

/// Veiling ("mixed pixel", "phantom point") returns: where a beam straddles a depth edge the sensor
/// reports ranges between the foreground and the background, leaving a veil of points along the line
/// of sight behind every edge. The filter bins the scan into a spherical range image around the sensor
/// and flags a point that has, among its angular neighbours, both a much nearer and a much farther
/// return (range jumps) whose segments to it run nearly along its beam (incidence below
/// max_incidence_deg): it lies between two surfaces on its own line of sight. The true points of a
/// depth edge have a jump on one side only and are kept; points of a surface seen at a grazing angle
/// below max_incidence_deg can be flagged too (floors far from the sensor).
struct VeilingFilterOptions {
    double bin_deg = 0.25;           ///< angular resolution of the range image (azimuth and elevation)
    int neighbourhood = 2;           ///< neighbours ±this many bins in each direction are compared
    double min_jump_m = 0.2;         ///< a range jump is at least this ...
    double min_jump_fraction = 0.03; ///< ... and this fraction of the point's range
    double max_incidence_deg = 8.0;  ///< angle between the neighbour segment and the beam

    void validate() const;
};

/// Flags the veiling returns of one scan, points in the sensor's frame (origin at the sensor).
/// Returns one bool per point (true: spurious). Non-finite points are never flagged.
std::vector<bool> find_veiling_points(const PointSpan& points_sensor, const VeilingFilterOptions& options = {});

/// The points that find_veiling_points keeps (packed xyz doubles), for integration.
std::vector<double> remove_veiling_points(const PointSpan& points_sensor, const VeilingFilterOptions& options = {},
                                          std::size_t* removed = nullptr);

}  // namespace sensors
}  // namespace crmap
