#include "common.h"

#include <filesystem>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "crmap/errors.h"
#include "crmap/files.h"

namespace crmap_cli {

const CLI::Validator kCount(
    [](std::string& value) -> std::string {
        const auto first = value.find_first_not_of(" \t");
        if (first != std::string::npos && value[first] == '-') return "must not be negative, got " + value;
        return {};
    },
    ">= 0");

const CLI::Validator kOutputFile(
    [](std::string& value) -> std::string {
        if (value.empty()) return "names no file";
        if (is_dir(value)) return value + " is a folder; name a file";
        const auto slash = value.find_last_of('/');
        const std::string folder = slash == std::string::npos ? "." : value.substr(0, slash == 0 ? 1 : slash);
        if (!is_dir(folder)) return "the folder " + folder + " does not exist";
        return {};
    },
    "FILE");

std::string joined(const std::vector<std::string>& names) {
    std::string list;
    for (const std::string& n : names) list += (list.empty() ? "" : ", ") + n;
    return list;
}

std::string resolve_data_dir(const std::string& option) {
    if (!option.empty()) return option;
    const char* env = std::getenv("CRMAP_DATA");
    return (env && *env) ? env : "../shared/data";
}

void write_file_atomic(const std::string& path, const std::string& bytes) {
    if (is_dir(path)) throw crmap::IoError(path + ": is a folder; cannot write a file there");
    crmap::write_file_atomic(path, bytes, "write");
}

bool is_dir(const std::string& p) {
    std::error_code ec;
    return std::filesystem::is_directory(p, ec);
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

}  // namespace crmap_cli
