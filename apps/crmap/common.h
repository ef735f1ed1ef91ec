// Helpers shared by the tool's commands.
#pragma once

#include <CLI/CLI.hpp>

#include <chrono>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "crmap/bench/text.h"

namespace crmap_cli {

using crmap::bench::grouped;
using crmap::bench::human_bytes;

/// A subcommand of the tool: registered on the app with its options by its add_*_command function;
/// run() is called when it was chosen and returns the process's exit code.
struct Command {
    CLI::App* app = nullptr;
    std::function<int()> run;
};

/// Counts (frames, repeats, bytes, seeds) are never negative. CLI11 2.1 converts "-3" into an unsigned
/// option by wrapping it to 2^64 - 3 and lets a negative int through, so the text is checked first.
extern const CLI::Validator kCount;

/// An output file's path: checked when the command line is read, so that a missing folder fails before
/// the work, not after it. The path must not be a folder, and its folder must exist.
extern const CLI::Validator kOutputFile;

using Clock = std::chrono::steady_clock;
inline double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

/// The names, separated by ", " (the tool's lists of what an option takes).
std::string joined(const std::vector<std::string>& names);

/// --data if given, else $CRMAP_DATA, else ../shared/data.
std::string resolve_data_dir(const std::string& option);
bool is_dir(const std::string& path);
/// The whole of a text file the tool reads itself (a config). Throws crmap::IoError naming the path
/// (and `what` it was meant to be) if it is a folder or cannot be opened or read.
std::string read_text_file(const std::string& path, const std::string& what);

/// Writes `bytes` to `path` through a temporary file beside it and a rename, so that readers see the
/// old file or the new one, never a part. Throws crmap::IoError.
void write_file_atomic(const std::string& path, const std::string& bytes);

}  // namespace crmap_cli
