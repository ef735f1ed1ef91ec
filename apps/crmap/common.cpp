#include "common.h"

#include <sys/stat.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "crmap/errors.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/hku.h"

namespace crmap_cli {

const CLI::Validator kCount(
    [](std::string& value) -> std::string {
        const auto first = value.find_first_not_of(" \t");
        if (first != std::string::npos && value[first] == '-') return "must not be negative, got " + value;
        return {};
    },
    ">= 0");

std::string resolve_data_dir(const std::string& option) {
    if (!option.empty()) return option;
    const char* env = std::getenv("CRMAP_DATA");
    return (env && *env) ? env : "../shared/data";
}

void write_file_atomic(const std::string& path, const std::string& bytes) {
    if (is_dir(path)) throw crmap::IoError(path + ": is a folder; cannot write a file there");
    const std::string tmp = path + ".tmp";
    {
        std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
        f.write(bytes.data(), std::streamsize(bytes.size()));
        if (!f) throw crmap::IoError(path + ": cannot write " + tmp);
    }
    if (std::rename(tmp.c_str(), path.c_str()) != 0) {
        std::remove(tmp.c_str());
        throw crmap::IoError(path + ": cannot rename " + tmp + " over it");
    }
}

bool is_dir(const std::string& p) {
    struct stat st;
    return ::stat(p.c_str(), &st) == 0 && S_ISDIR(st.st_mode);
}

bool path_exists(const std::string& p) {
    struct stat st;
    return ::stat(p.c_str(), &st) == 0;
}

std::string read_text_file(const std::string& path, const std::string& what) {
    if (is_dir(path)) throw crmap::IoError(path + ": is a folder, not a " + what);
    std::ifstream in(path, std::ios::binary);
    if (!in) throw crmap::IoError(path + ": cannot open the " + what);
    std::ostringstream text;
    text << in.rdbuf();
    if (in.bad()) throw crmap::IoError(path + ": cannot read the " + what);
    return text.str();
}

std::uint64_t file_size(const std::string& p) {
    struct stat st;
    return ::stat(p.c_str(), &st) == 0 ? std::uint64_t(st.st_size) : 0;
}

std::string human_bytes(double b) {
    const char* unit[] = {"B", "KiB", "MiB", "GiB", "TiB"};
    int u = 0;
    while (b >= 1024.0 && u < 4) {
        b /= 1024.0;
        ++u;
    }
    char s[32];
    std::snprintf(s, sizeof s, u == 0 ? "%.0f %s" : "%.2f %s", b, unit[u]);
    return s;
}

std::string grouped(std::uint64_t v) {
    std::string s = std::to_string(v);
    for (int i = int(s.size()) - 3; i > 0; i -= 3) s.insert(std::size_t(i), ",");
    return s;
}

std::vector<Frame> load_hku_frames(const std::string& hku_dir, int max_frames) {
    const auto seq = crmap::sensors::HkuSequence::open(hku_dir);
    std::size_t n = seq.size();
    if (max_frames > 0) n = std::min(n, std::size_t(max_frames));
    std::vector<Frame> frames(n);
    for (std::size_t i = 0; i < n; ++i) {
        frames[i].points_world = seq.points_world(i).xyz;
        frames[i].origin_world = seq[i].origin_world;
    }
    return frames;
}

namespace {

std::uint64_t status_kib(const char* key) {
    std::ifstream in("/proc/self/status");
    std::string line;
    const std::string k = std::string(key) + ":";
    while (std::getline(in, line))
        if (line.compare(0, k.size(), k) == 0) return std::strtoull(line.c_str() + k.size(), nullptr, 10);
    return 0;
}

}  // namespace

std::uint64_t peak_resident_bytes() { return status_kib("VmHWM") * 1024; }

}  // namespace crmap_cli
