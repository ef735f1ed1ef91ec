// Shared by the fuzz targets: run one parse, accept crmap's errors only.
#pragma once

#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <string>

#include "crmap/errors.h"

template <class Parse>
int fuzz_one(const std::uint8_t* data, std::size_t size, Parse&& parse) {
    const std::string bytes(reinterpret_cast<const char*>(data), size);
    try {
        parse(bytes);
    } catch (const crmap::Error&) {
        // A clear, typed rejection is the expected outcome for malformed input.
    }
    return 0;
}

// A per-process scratch file in memory-backed /dev/shm for readers that need a path.
inline std::string scratch_path(const char* tag) {
    return "/dev/shm/crmap-fuzz-" + std::string(tag) + "-" + std::to_string(::getpid());
}

inline void write_file(const std::string& path, const std::string& bytes) {
    std::FILE* f = std::fopen(path.c_str(), "wb");
    if (!f) return;
    std::fwrite(bytes.data(), 1, bytes.size(), f);
    std::fclose(f);
}
