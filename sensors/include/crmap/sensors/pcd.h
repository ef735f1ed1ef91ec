// A reader for PCD point-cloud files (PCL's format, v0.5–0.7), DATA ascii, binary or binary_compressed, without PCL.
#pragma once

#include <string>
#include <vector>

#include "crmap/sensors/limits.h"

namespace crmap {
namespace sensors {

/// The x, y, z of every point of a PCD file, packed as float triples (metres, the file's frame).
struct PointCloudXYZ {
    std::vector<float> xyz;
    std::size_t size() const { return xyz.size() / 3; }
};

/// Reads the x, y, z fields (TYPE F, SIZE 4 or 8) of a PCD file with DATA ascii, binary or
/// binary_compressed (LZF, as PCL writes it); other fields are skipped. No PCL needed. Throws IoError
/// if the file cannot be read, FormatError naming the file and the line (header, ascii data) or byte
/// offset (binary data) where it departs from the format (a declared size the bytes present cannot
/// hold included), and CapacityError when compressed data would inflate past `limits`.
PointCloudXYZ read_pcd(const std::string& path, const InflateLimits& limits = InflateLimits{});

}  // namespace sensors
}  // namespace crmap
