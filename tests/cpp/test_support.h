// Helpers shared by the C++ tests.
#pragma once

#include <gtest/gtest.h>

#include <sys/stat.h>
#include <unistd.h>

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <mutex>
#include <string>
#include <system_error>
#include <vector>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "map_file_bytes.h"

namespace crmap_test {

/// The real data directory: $CRMAP_DATA, else ../shared/data beside the checkout.
inline std::string data_dir() {
    const char* env = std::getenv("CRMAP_DATA");
    if (env && *env) return env;
    return std::string(CRMAP_SOURCE_DIR) + "/../shared/data";
}

/// Map::load(path) throws a FormatError whose text holds `why`.
inline void expect_load_refused(const std::string& path, const std::string& why) {
    try {
        crmap::Map::load(path);
        ADD_FAILURE() << path << " loaded; expected: " << why;
    } catch (const crmap::FormatError& e) {
        EXPECT_NE(std::string(e.what()).find(why), std::string::npos) << e.what();
    }
}

inline bool exists(const std::string& path) {
    struct stat st;
    return ::stat(path.c_str(), &st) == 0;
}

/// Everything observable about a map, for exact comparisons (indices, beliefs, means, stds).
struct MapSnapshot {
    std::vector<crmap::VoxelIndex> index;
    std::vector<float> belief, mean, std;
    bool operator==(const MapSnapshot& o) const {
        return index == o.index && belief == o.belief && mean == o.mean && std == o.std;
    }
};

inline MapSnapshot snapshot(const crmap::Map& map) {
    MapSnapshot s;
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        s.index.push_back(v.index);
        s.belief.insert(s.belief.end(), v.belief, v.belief + map.levels());
        s.mean.push_back(v.mean);
        s.std.push_back(v.std);
    });
    return s;
}

/// One simulated sweep: where it was taken from and its world points (x, y, z packed).
struct Sweep {
    crmap::Vec3 origin;
    std::vector<double> points;
};

/// n sweeps of the analytic room with the pillar from poses along a diagonal, rays_azimuth rays per ring.
inline std::vector<Sweep> room_sweeps(int n, int rays_azimuth) {
    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    crmap::sensors::SimulatedLidar lidar;
    lidar.rays_azimuth = rays_azimuth;
    std::vector<Sweep> out;
    for (int k = 0; k < n; ++k) {
        const crmap::Vec3 o{-2.0 + 0.8 * k, -1.0 + 0.4 * k, 1.0 + 0.1 * k};
        out.push_back({o, lidar.scan(scene, o, std::uint64_t(k))});
    }
    return out;
}

/// Whether an OpenCL device can run the backend here (PoCL on CPUs).
inline bool have_opencl() {
    try {
        crmap::Map m;
        crmap::IntegratorOptions o;
        o.backend = crmap::Backend::OpenCL;
        crmap::Integrator integ(m, o);
        return true;
    } catch (const crmap::BackendError&) {
        return false;
    }
}

/// The directories temp_dir made in this process, removed with their files once every test has run,
/// unless one failed (then they stay for a look, as they do with CRMAP_KEEP_TEST_DIRS set). A forked
/// child (the tests that kill a saving process) leaves by _exit or SIGKILL and removes nothing.
class TempDirs : public ::testing::Environment {
public:
    static TempDirs& instance() {
        static TempDirs* dirs = [] {
            auto* d = new TempDirs;
            ::testing::AddGlobalTestEnvironment(d);  // gtest owns it
            return d;
        }();
        return *dirs;
    }
    void add(const std::string& dir) {
        std::lock_guard<std::mutex> lock(mutex_);
        dirs_.push_back(dir);
    }
    void TearDown() override {
        const char* keep = std::getenv("CRMAP_KEEP_TEST_DIRS");
        if ((keep && *keep) || !::testing::UnitTest::GetInstance()->Passed() || ::getpid() != owner_) return;
        std::lock_guard<std::mutex> lock(mutex_);
        for (const std::string& dir : dirs_) {
            std::error_code ignored;
            std::filesystem::remove_all(dir, ignored);
        }
        dirs_.clear();
    }

private:
    std::mutex mutex_;
    std::vector<std::string> dirs_;
    const pid_t owner_ = ::getpid();
};

// Registered before RUN_ALL_TESTS starts, as gtest wants its environments.
inline const bool kTempDirsRegistered = (TempDirs::instance(), true);

/// A fresh, empty temporary directory, removed after the run (TempDirs).
inline std::string temp_dir(const std::string& tag) {
    std::string tmpl = "/tmp/crmap-test-" + tag + "-XXXXXX";
    std::vector<char> buf(tmpl.begin(), tmpl.end());
    buf.push_back('\0');
    const char* d = ::mkdtemp(buf.data());
    if (!d) return std::string();
    TempDirs::instance().add(d);
    return d;
}

/// Sets an environment variable for a scope ("" unsets it) and restores its earlier value.
class ScopedEnv {
public:
    ScopedEnv(const char* name, const char* value) : name_(name) {
        if (const char* old = std::getenv(name)) old_ = old, had_ = true;
        if (*value)
            ::setenv(name, value, 1);
        else
            ::unsetenv(name);
    }
    ~ScopedEnv() {
        if (had_)
            ::setenv(name_.c_str(), old_.c_str(), 1);
        else
            ::unsetenv(name_.c_str());
    }
    ScopedEnv(const ScopedEnv&) = delete;
    ScopedEnv& operator=(const ScopedEnv&) = delete;

private:
    std::string name_, old_;
    bool had_ = false;
};

}  // namespace crmap_test
