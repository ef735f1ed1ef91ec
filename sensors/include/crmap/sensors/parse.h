// The readers' parsers, from bytes already in memory: data received over a network, taken from an
// archive or a database, or produced by another program. Each read_* function of the sensors layer is
// its parse_* here applied to the file's bytes, so a parser accepts exactly what its reader accepts,
// under the same bounds (docs/hostile-inputs.md), and returns the same result.
//
// `name` stands for the source in error messages, where the readers put the file's path: every parser
// rejects malformed input with a FormatError naming `name`, what was expected and, where the bytes
// depart from the format at one place, the line ("name:12: ...", text formats) or the byte offset
// ("name: byte 40: ...", binary formats), and returns nothing partial. No parser reads a file or
// decompresses: give it the decompressed bytes (the readers decompress .gz and .bz2 files, chosen by
// their name, before parsing).
#pragma once

#include <string>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/image.h"
#include "crmap/sensors/limits.h"
#include "crmap/sensors/pcd.h"

namespace crmap {
namespace sensors {

/// A PCD point cloud, as read_pcd reads a file: the x, y, z fields (TYPE F, SIZE 4 or 8) of DATA
/// ascii, binary or binary_compressed (LZF, as PCL writes it), other fields skipped. FormatError
/// naming `name` and the line (header, ascii data) or byte offset (binary data) where the bytes depart
/// from the format, a declared size that the bytes present cannot hold included; CapacityError when
/// compressed data would inflate past `limits`.
PointCloudXYZ parse_pcd(const std::string& bytes, const std::string& name, const InflateLimits& limits = InflateLimits{});

/// A non-interlaced PNG of bit depth 8 or 16, grey, grey + alpha, RGB or RGBA, as read_png reads a
/// file (every chunk's CRC checked; palette and interlaced images rejected). FormatError naming `name`
/// and the byte offset.
PngImage parse_png(const std::string& bytes, const std::string& name);

/// A one-channel PFM ("Pf"), rows returned top to bottom, as read_pfm reads a file. FormatError naming
/// `name` and the byte offset.
FloatImage parse_pfm(const std::string& bytes, const std::string& name);

/// Plain text points, one "x y z" per line in metres ('#' comments allowed), as read_xyz reads an
/// uncompressed file. FormatError naming `name` and the line.
PointCloudXYZ parse_xyz(const std::string& text, const std::string& name);

/// An OctoMap ScanGraph (.graph, little-endian; edges read and ignored), as read_scan_graph reads a
/// file. FormatError naming `name` and the byte offset, a node or point count the bytes cannot hold
/// included (checked before anything is allocated).
std::vector<ScanNode> parse_scan_graph(const std::string& bytes, const std::string& name);

/// The FLASER lines of a CARMEN log (other message types skipped), as read_carmen reads an
/// uncompressed log. FormatError naming `name` and the line, or only `name` when no line is a FLASER
/// line (another kind of file, or a log of other laser messages).
std::vector<CarmenScan> parse_carmen(const std::string& text, const std::string& name);

/// A Middlebury 2014 calib.txt (key=value lines, cam0=[f 0 cx; 0 f cy; 0 0 1], doffs, baseline in
/// millimetres), as StereoCalibration::read_middlebury reads a file. FormatError naming `name` and the
/// line, or only `name` when cam0, doffs or baseline is missing or the baseline is not > 0.
StereoCalibration parse_middlebury_calib(const std::string& text, const std::string& name);

/// Poses as 3×4 row-major [R | t] rows, one per line (blank lines skipped), as read_kitti_poses reads a
/// file; R is orthonormalised within Pose::kMaxRotationDeviation. FormatError naming `name` and the line.
std::vector<Pose> parse_kitti_poses(const std::string& text, const std::string& name);

/// Every row of a TUM RGB-D association file (rgb depth tx ty tz qx qy qz qw), each frame's depth_path
/// the row's depth image under `dir`, whether or not it exists (TumSequence::open keeps the rows whose
/// image is present). FormatError naming `name` and the line.
std::vector<TumFrame> parse_tum_association(const std::string& text, const std::string& name, const std::string& dir);

}  // namespace sensors
}  // namespace crmap
