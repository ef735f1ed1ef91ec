#include "common.h"

#include <sys/stat.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "crmap/errors.h"
#include "crmap/sensors/datasets.h"

namespace crmap_cli {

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

}  // namespace crmap_cli
