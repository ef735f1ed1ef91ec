// Helpers shared by the tool's commands.
#pragma once

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include "crmap/geometry.h"
#include "crmap/sensors/lidar.h"

namespace crmap_cli {

using Clock = std::chrono::steady_clock;
inline double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

/// --data if given, else $CRMAP_DATA, else ../shared/data.
std::string resolve_data_dir(const std::string& option);
bool is_dir(const std::string& path);
bool path_exists(const std::string& path);
/// The whole of a text file the tool reads itself (a config). Throws crmap::IoError naming the path
/// (and `what` it was meant to be) if it is a folder or cannot be opened or read.
std::string read_text_file(const std::string& path, const std::string& what);
std::uint64_t file_size(const std::string& path);
std::string human_bytes(double bytes);
std::string grouped(std::uint64_t v);

/// One sweep ready to integrate: world-frame points (packed xyz) and the sensor origin.
struct Frame {
    std::vector<float> points_world;
    crmap::Vec3 origin_world;
};

/// Writes `bytes` to `path` through a temporary file beside it and a rename, so that readers see the
/// old file or the new one, never a part. Throws crmap::IoError.
void write_file_atomic(const std::string& path, const std::string& bytes);

}  // namespace crmap_cli
