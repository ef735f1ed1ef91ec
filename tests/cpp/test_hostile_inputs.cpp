// Hostile inputs of the readers: crafted files that wrap a size computation or claim far more than
// they hold (fuzz/hostile_cases.h) are each refused with a typed error that names the file and the
// claim, in a child process whose address space is capped, so that an attempt to allocate what the
// file claims fails the test instead of the machine. Paths that are directories or missing get an
// IoError that names the path and what is wrong. The caps themselves (InflateLimits,
// BtImportOptions::max_voxels) are checked against inputs built here.
#include <gtest/gtest.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>

#include "../../fuzz/hostile_cases.h"
#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/image.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/limits.h"
#include "crmap/sensors/octomap_io.h"
#include "crmap/sensors/pcd.h"
#include "map_file_bytes.h"
#include "test_support.h"

#if defined(__SANITIZE_ADDRESS__)
#define CRMAP_TEST_ASAN 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define CRMAP_TEST_ASAN 1
#endif
#endif

namespace {

namespace cs = crmap::sensors;
namespace ch = crmap_hostile;

void write_bytes(const std::string& path, const std::string& bytes) {
    std::ofstream(path, std::ios::binary | std::ios::trunc).write(bytes.data(), std::streamsize(bytes.size()));
}

bool have_octomap() {
    try {
        cs::import_bt("/nonexistent.bt");
    } catch (const crmap::BackendError&) {
        return false;
    } catch (const crmap::Error&) {
    }
    return true;
}

void read_with(const std::string& reader, const std::string& path) {
    if (reader == "pcd") cs::read_pcd(path);
    else if (reader == "png") cs::read_png(path);
    else if (reader == "pfm") cs::read_pfm(path);
    else if (reader == "xyz") cs::read_xyz(path);
    else if (reader == "carmen") cs::read_carmen(path);
    else if (reader == "graph") cs::read_scan_graph(path);
    else if (reader == "bt") cs::import_bt(path);
    else throw std::logic_error("unknown reader " + reader);
}

// A field of /proc/self/status in kB (VmSize, VmRSS, VmHWM); -1 if absent.
long status_kb(const char* field) {
    std::ifstream in("/proc/self/status");
    std::string line;
    const std::string key = std::string(field) + ":";
    while (std::getline(in, line))
        if (line.rfind(key, 0) == 0) return std::stol(line.substr(key.size()));
    return -1;
}

struct ChildOutcome {
    char kind = '?';       ///< F FormatError, C CapacityError, I IoError, E other crmap error, A bad_alloc, X other, N none
    std::string message;
    long rss_growth_kb = -1;  ///< peak resident growth while reading (VmHWM after reset), -1 if unknown
    std::string failure;      ///< set when the child did not report (a crash, a signal)
};

// Runs `fn` in a child process. Outside ASan the child's address space may grow by at most
// `bound_bytes` (RLIMIT_AS: deterministic, unaffected by other processes on a shared machine); under
// ASan, which reserves terabytes of shadow memory, that limit cannot be set and only the outcome is
// checked. The peak resident growth is measured either way (VmHWM after resetting it).
ChildOutcome run_bounded(std::uint64_t bound_bytes, const std::function<void()>& fn) {
    int fds[2];
    if (::pipe(fds) != 0) return {'?', "", -1, "pipe failed"};
    std::fflush(nullptr);
    const pid_t pid = ::fork();
    if (pid < 0) return {'?', "", -1, "fork failed"};
    if (pid == 0) {
        ::close(fds[0]);
#ifndef CRMAP_TEST_ASAN
        const rlim_t limit = rlim_t(status_kb("VmSize")) * 1024 + rlim_t(bound_bytes);
        const rlimit rl{limit, limit};
        ::setrlimit(RLIMIT_AS, &rl);
#else
        (void)bound_bytes;
#endif
        { std::ofstream("/proc/self/clear_refs") << "5"; }  // resets VmHWM to the current RSS
        const long rss0 = status_kb("VmRSS");
        char kind = 'N';
        std::string msg;
        try {
            fn();
        } catch (const crmap::FormatError& e) {
            kind = 'F', msg = e.what();
        } catch (const crmap::CapacityError& e) {
            kind = 'C', msg = e.what();
        } catch (const crmap::IoError& e) {
            kind = 'I', msg = e.what();
        } catch (const crmap::Error& e) {
            kind = 'E', msg = e.what();
        } catch (const std::bad_alloc& e) {
            kind = 'A', msg = e.what();
        } catch (const std::exception& e) {
            kind = 'X', msg = e.what();
        }
        const long hwm = status_kb("VmHWM");
        const std::string report = std::string(1, kind) + "\n" + std::to_string(hwm >= 0 && rss0 >= 0 ? hwm - rss0 : -1) + "\n" + msg;
        const ssize_t w = ::write(fds[1], report.data(), report.size());
        (void)w;
        ::_exit(0);
    }
    ::close(fds[1]);
    std::string got;
    char buf[4096];
    ssize_t n;
    while ((n = ::read(fds[0], buf, sizeof buf)) > 0) got.append(buf, std::size_t(n));
    ::close(fds[0]);
    int status = 0;
    ::waitpid(pid, &status, 0);
    ChildOutcome out;
    if (!WIFEXITED(status) || WEXITSTATUS(status) != 0 || got.size() < 2) {
        out.failure = WIFSIGNALED(status) ? "the reader was killed by signal " + std::to_string(WTERMSIG(status))
                                          : "the child reported nothing (status " + std::to_string(status) + ")";
        return out;
    }
    out.kind = got[0];
    const std::size_t nl = got.find('\n', 2);
    out.rss_growth_kb = std::stol(got.substr(2, nl - 2));
    out.message = nl == std::string::npos ? "" : got.substr(nl + 1);
    return out;
}

// The documented bound of every reader on any input (docs/hostile-inputs.md): 64× the file's size,
// plus 32 MiB for what the reader's libraries set up on first use (zlib's and bzip2's state, OctoMap's
// tree of a small file, the 1 MiB InflateLimits floor, allocator arenas).
constexpr std::uint64_t kMemoryRatio = 64;
constexpr std::uint64_t kMemorySlack = std::uint64_t(32) << 20;

TEST(HostileInputs, EveryCraftedCaseIsATypedErrorWithinTheMemoryBound) {
    const std::string dir = crmap_test::temp_dir("hostile");
    const bool octomap = have_octomap();
    int checked = 0;
    for (const ch::Case& c : ch::cases()) {
        if (c.reader == "bt" && !octomap) continue;
        SCOPED_TRACE(c.name);
        const std::string path = dir + "/" + c.name;
        write_bytes(path, c.bytes);
        const std::uint64_t bound = kMemoryRatio * c.bytes.size() + kMemorySlack;
        const ChildOutcome r = run_bounded(bound, [&] { read_with(c.reader, path); });
        ASSERT_TRUE(r.failure.empty()) << r.failure;
        const char want = c.expect == ch::Expect::Format ? 'F' : 'C';
        EXPECT_EQ(r.kind, want) << "got '" << r.kind << "': " << r.message;
        EXPECT_NE(r.message.find(path), std::string::npos) << "the error does not name the file: " << r.message;
        EXPECT_NE(r.message.find(c.phrase), std::string::npos) << "expected '" << c.phrase << "' in: " << r.message;
#ifndef CRMAP_TEST_ASAN
        // RLIMIT_AS already stops any allocation past the bound; the resident growth is the honest
        // figure to report and must lie within it too.
        ASSERT_GE(r.rss_growth_kb, 0);
        EXPECT_LE(std::uint64_t(r.rss_growth_kb) * 1024, bound) << c.bytes.size() << "-byte input";
#endif
        std::printf("  %-26s %8zu bytes  peak RSS growth %6ld kB  %s\n", c.name.c_str(), c.bytes.size(), r.rss_growth_kb,
                    r.message.substr(r.message.find(": ") + 2, 100).c_str());
        ++checked;
    }
    EXPECT_GE(checked, 13);
}

TEST(HostileInputs, TheBoundStopsAReaderThatAllocatesWhatAFileClaims) {
    // The harness itself: an allocation of what a crafted PNG claims (32 GiB) is stopped by the
    // address-space cap and reported as bad_alloc, not a crash or a success.
#ifdef CRMAP_TEST_ASAN
    GTEST_SKIP() << "under ASan the address-space cap cannot be set (ASan reserves its shadow memory)";
#else
    const ChildOutcome r = run_bounded(kMemorySlack, [] {
        std::vector<unsigned char> raw(std::size_t(65536) * (65536 * 8 + 1));
        raw[raw.size() / 2] = 1;
        // The buffer escapes, so that no compiler may leave the allocation out (Clang elided it).
        asm volatile("" : : "r"(raw.data()) : "memory");
    });
    ASSERT_TRUE(r.failure.empty()) << r.failure;
    EXPECT_EQ(r.kind, 'A');
#endif
}

// --- map files crafted to carry a valid checksum ----------------------------------------------

// The offset of the `nth` occurrence of `pattern` in `bytes`; fails the test if there is none.
std::size_t find_in(const std::string& bytes, const std::string& pattern, int nth = 0) {
    std::size_t at = 0;
    for (int k = 0;; ++k, ++at) {
        at = bytes.find(pattern, at);
        if (at == std::string::npos) {
            ADD_FAILURE() << "pattern not found in the saved map";
            return 0;
        }
        if (k == nth) return at;
    }
}

template <class T>
void put(std::string& bytes, std::size_t at, T value) {
    std::memcpy(&bytes[at], &value, sizeof value);
}

using crmap_test::little_endian;
using crmap_test::vdb_string;

TEST(HostileInputs, MapFilesCraftedToPassTheChecksumAreRefusedBeforeOpenVdbReadsThem) {
    // OpenVDB 10's reader takes every size in its stream on trust: it zero-fills strings and metadata
    // of any declared length (a 1 GB string from a 4-byte field), reads a negative chunk size's bytes
    // into a leaf's 2 KiB buffer before checking it, and leaks the node it is reading when a chunk fails
    // to decompress. The checksum keeps out damaged files, not crafted ones: each field below is changed
    // in a saved map, the trailer recomputed, and the load must be a FormatError naming the file and
    // the field, within the readers' memory bound, with the map file's every other check passed.
    const std::string dir = crmap_test::temp_dir("vdbcraft");
    crmap::MapOptions o;
    o.levels = 4;
    o.voxel_size_m = 0.5;
    crmap::Map map(o);
    {
        crmap::Integrator integ(map);
        const double points[] = {2.0, 0.0, 0.0, 0.0, 1.6, 0.3, -1.2, -1.2, 0.0};
        cs::integrate_points(integ, crmap::PointSpan(points, 3), {0, 0, 0}, cs::LidarModel{});
    }
    const std::string saved = dir + "/saved.vdb";
    map.save(saved);
    std::string file;
    {
        std::ifstream in(saved, std::ios::binary);
        file.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
    }
    const std::string body = file.substr(0, file.size() - 24);  // without the trailer
    ASSERT_EQ(crmap_test::with_map_trailer(body), file);

    // Where the fields are, from the layout OpenVDB writes (magic 8, version 4, library 8, offsets flag 1,
    // then the UUID; each grid's descriptor: name, type, parent, then its three int64 positions).
    const std::size_t uuid = 21;
    const std::size_t format_size = find_in(body, vdb_string("crmap_format") + vdb_string("string")) + 4 + 12 + 4 + 6;
    const std::size_t delayed = find_in(body, vdb_string("__delayedload")) + 4 + 13;  // its value size; the count follows
    const std::size_t descriptor = find_in(body, vdb_string("occupancy_mean") + vdb_string("Tree_float_5_4_3") + vdb_string(""));
    const std::size_t positions = descriptor + 4 + 14 + 4 + 16 + 4;
    const auto grid_pos = std::int64_t(little_endian(body, positions, 8)), block_pos = std::int64_t(little_endian(body, positions + 8, 8));
    const std::size_t half = find_in(body, vdb_string("is_saved_as_half_float") + vdb_string("bool")) + 4 + 22 + 4 + 4 + 4;
    const std::size_t transform = find_in(body, vdb_string("UniformScaleMap"));
    const std::size_t children = transform + 4 + 15 + 120 + 4 + 4 + 4;  // buffer count, background, tiles
    const std::size_t upper_code = children + 4 + 12 + 4096 + 4096;      // the first child's values
    const std::size_t leaf_code = std::size_t(block_pos) + 64;           // the first leaf's values
    ASSERT_GT(std::uint64_t(grid_pos), descriptor);
    ASSERT_EQ(little_endian(body, children - 4, 4), 0u) << "a saved map's root has no tiles";
    ASSERT_GE(little_endian(body, children, 4), 1u);
    ASSERT_EQ(body[upper_code], 0) << "node values stored under their active mask, no inactive values";
    ASSERT_EQ(body[leaf_code], 0);
    ASSERT_EQ(body[half], 0);

    struct Craft {
        const char* name;
        std::function<void(std::string&)> change;
        const char* phrase;
    };
    const std::vector<Craft> crafts = {
        {"a metadata string of 1 GiB", [&](std::string& b) { put<std::uint32_t>(b, format_size, 1u << 30); },
         "metadata 'crmap_format' claims 1073741824 bytes"},
        {"delayed-load metadata for 2^31 leaves", [&](std::string& b) { put<std::uint32_t>(b, delayed + 4, 1u << 31); },
         "delayed-load metadata claims 2147483648 leaves"},
        {"a UUID with a blank, which OpenVDB's parser skips", [&](std::string& b) { b[uuid + 3] = ' '; }, "UUID"},
        {"a grid whose end position is its own descriptor",
         [&](std::string& b) { put<std::int64_t>(b, positions + 16, std::int64_t(descriptor)); }, "do not follow its descriptor"},
        {"a grid stored as half floats", [&](std::string& b) { b[half] = 1; }, "half floats"},
        {"a transform of another type", [&](std::string& b) { b[transform + 4 + 14] = 'q'; }, "has a transform of type 'UniformScaleMaq'"},
        {"a root that claims 2^31 more children",
         [&](std::string& b) { put<std::uint32_t>(b, children, std::uint32_t(little_endian(b, children, 4)) + (1u << 31)); }, "OpenVDB data, byte"},
        {"an upper node that claims all 32768 of its values stored", [&](std::string& b) { b[upper_code] = 6; },
         "does not decompress to 131072 bytes"},
        {"a mask compression code that does not exist", [&](std::string& b) { b[upper_code] = 7; }, "mask compression code 7"},
        {"a leaf's chunk of 1 MiB raw bytes (OpenVDB reads them into its 2 KiB buffer)",
         [&](std::string& b) { put<std::int64_t>(b, leaf_code + 1, -(std::int64_t(1) << 20)); }, "an uncompressed chunk of -1048576 bytes"},
        {"a leaf's chunk of 2^40 compressed bytes",
         [&](std::string& b) { put<std::int64_t>(b, leaf_code + 1, std::int64_t(1) << 40); }, "a compressed chunk claims 1099511627776 bytes"},
    };
    for (const Craft& c : crafts) {
        SCOPED_TRACE(c.name);
        std::string crafted = body;
        c.change(crafted);
        ASSERT_NE(crafted, body);
        const std::string path = dir + "/crafted.vdb";
        const std::string bytes = crmap_test::with_map_trailer(crafted);
        write_bytes(path, bytes);
        const std::uint64_t bound = kMemoryRatio * bytes.size() + kMemorySlack;
        const ChildOutcome r = run_bounded(bound, [&] { crmap::Map::load(path); });
        ASSERT_TRUE(r.failure.empty()) << r.failure;
        EXPECT_EQ(r.kind, 'F') << "got '" << r.kind << "': " << r.message;
        EXPECT_NE(r.message.find("load " + path + ": "), std::string::npos) << r.message;
        EXPECT_NE(r.message.find(c.phrase), std::string::npos) << "expected '" << c.phrase << "' in: " << r.message;
#ifndef CRMAP_TEST_ASAN
        ASSERT_GE(r.rss_growth_kb, 0);
        EXPECT_LE(std::uint64_t(r.rss_growth_kb) * 1024, bound) << bytes.size() << "-byte file";
#endif
    }
    // The same bytes unchanged load as the map that was saved.
    write_bytes(dir + "/again.vdb", crmap_test::with_map_trailer(body));
    EXPECT_EQ(crmap::Map::load(dir + "/again.vdb").num_voxels(), map.num_voxels());
}

TEST(HostileInputs, TheCheckOfTheOpenVdbPartPassesEveryMapItWrites) {
    // The check before OpenVDB's reader must refuse nothing OpenVDB writes: the arrays of its delayed-load
    // metadata (a byte and 8 bytes a leaf) are stored raw up to 48 bytes, padded to 128 below that and
    // compressed above, so leaf counts on both sides of each threshold (1 to 20, 40 to 60, 120 to 135) and
    // two larger ones are saved and loaded, with leaves spread over lower nodes, upper nodes and root
    // children (a leaf every 37 leaves along x and, for odd counts, below the origin too), in every
    // storage, with and without the lean tier.
    const std::string dir = crmap_test::temp_dir("vdbwalk");
    std::vector<int> counts = {300, 1000};
    for (int n = 1; n <= 20; ++n) counts.push_back(n);
    for (int n = 40; n <= 60; ++n) counts.push_back(n);
    for (int n = 120; n <= 135; ++n) counts.push_back(n);
    std::vector<float> belief;
    for (int leaves : counts) {
        crmap::MapOptions o;
        o.levels = 8;
        o.storage = leaves % 3 == 0 ? crmap::BeliefStorage::Float32 : leaves % 3 == 1 ? crmap::BeliefStorage::Float16 : crmap::BeliefStorage::Log8;
        o.compact_tolerance = leaves % 2 == 0 ? 0.03 : 0.0;
        crmap::Map map(o);
        belief.assign(8, 0.0f);
        belief[std::size_t(leaves % 8)] = 1.0f;
        std::vector<crmap::VoxelIndex> keys;
        for (int l = 0; l < leaves; ++l) keys.push_back({(l % 2 == 1 && leaves % 2 == 1 ? -1 : 1) * 8 * 37 * l, 8 * (l % 5), -8 * (l % 3)});
        map.set_belief(keys, belief.data());
        const std::string path = dir + "/map.vdb";
        map.save(path);
        try {
            const crmap::Map back = crmap::Map::load(path);
            ASSERT_EQ(back.num_voxels(), std::size_t(leaves));
        } catch (const crmap::FormatError& e) {
            FAIL() << leaves << " leaves: " << e.what();
        }
    }
}

// --- paths that are not readable files ---------------------------------------------------------

// Every reader, each given `path` (the named file of a data set reader sits inside it).
std::vector<std::pair<std::string, std::function<void(const std::string&)>>> every_reader() {
    return {
        {"x.pcd", [](const std::string& p) { cs::read_pcd(p); }},
        {"x.png", [](const std::string& p) { cs::read_png(p); }},
        {"x.pfm", [](const std::string& p) { cs::read_pfm(p); }},
        {"x.xyz", [](const std::string& p) { cs::read_xyz(p); }},
        {"x.xyz.bz2", [](const std::string& p) { cs::read_xyz(p); }},
        {"x.log.gz", [](const std::string& p) { cs::read_carmen(p); }},
        {"x.log", [](const std::string& p) { cs::read_carmen(p); }},
        {"x.graph", [](const std::string& p) { cs::read_scan_graph(p); }},
        {"poses.txt", [](const std::string& p) { cs::read_kitti_poses(p); }},
        {"calib.txt", [](const std::string& p) { cs::StereoCalibration::read_middlebury(p); }},
        {"x.bt", [](const std::string& p) { cs::import_bt(p); }},
    };
}

TEST(HostileInputs, ADirectoryGivenAsAFileIsAnIoErrorNamingThePath) {
    const std::string dir = crmap_test::temp_dir("dirs");
    const bool octomap = have_octomap();
    for (const auto& r : every_reader()) {
        if (r.first == "x.bt" && !octomap) continue;
        const std::string path = dir + "/" + r.first;
        ASSERT_EQ(::mkdir(path.c_str(), 0755), 0);
        try {
            r.second(path);
            ADD_FAILURE() << r.first << ": a directory was read";
        } catch (const crmap::IoError& e) {
            EXPECT_EQ(std::string(e.what()), path + ": is a directory, not a file");
        }
    }
    // The data set readers, with one of their files a directory.
    ASSERT_EQ(::mkdir((dir + "/hku").c_str(), 0755), 0);
    write_bytes(dir + "/hku/optimized_poses.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n");
    ASSERT_EQ(::mkdir((dir + "/hku/times.txt").c_str(), 0755), 0);
    try {
        cs::HkuSequence::open(dir + "/hku");
        ADD_FAILURE() << "times.txt as a directory was read";
    } catch (const crmap::IoError& e) {
        EXPECT_EQ(std::string(e.what()), dir + "/hku/times.txt: is a directory, not a file");
    }
    ASSERT_EQ(::mkdir((dir + "/tum").c_str(), 0755), 0);
    ASSERT_EQ(::mkdir((dir + "/tum/my_association.txt").c_str(), 0755), 0);
    EXPECT_THROW(cs::TumSequence::open(dir + "/tum"), crmap::IoError);
}

TEST(HostileInputs, AMissingFileIsAnIoErrorSayingSo) {
    const std::string dir = crmap_test::temp_dir("missing");
    const bool octomap = have_octomap();
    for (const auto& r : every_reader()) {
        if (r.first == "x.bt" && !octomap) continue;
        const std::string path = dir + "/" + r.first;
        try {
            r.second(path);
            ADD_FAILURE() << r.first << ": a missing file was read";
        } catch (const crmap::IoError& e) {
            EXPECT_EQ(std::string(e.what()), path + ": cannot open for reading: No such file or directory");
        }
    }
}

// --- the caps, against inputs built here -------------------------------------------------------

TEST(HostileInputs, InflateAllowanceIsTheRatioWithinTheFloorAndTheCap) {
    const cs::InflateLimits l;
    EXPECT_EQ(l.allowance(0), std::uint64_t(1) << 20);               // the floor
    EXPECT_EQ(l.allowance(100000), std::uint64_t(6400000));          // 64× the input
    EXPECT_EQ(l.allowance(std::uint64_t(1) << 40), std::uint64_t(1) << 32);  // the absolute cap
    EXPECT_EQ(l.allowance(UINT64_MAX), std::uint64_t(1) << 32);      // the product saturates, never wraps
}

std::string xyz_text(int n) {
    std::string t;
    for (int k = 0; k < n; ++k) t += std::to_string(k) + " " + std::to_string(0.5 * k) + " -" + std::to_string(k % 7) + "\n";
    return t;
}

TEST(HostileInputs, CompressedReadersAcceptConcatenatedStreamsAndHonourTheirLimits) {
    const std::string dir = crmap_test::temp_dir("inflate");
    const std::string a = xyz_text(3000), b = xyz_text(40);
    write_bytes(dir + "/plain.xyz", a + b);
    const auto want = cs::read_xyz(dir + "/plain.xyz");
    ASSERT_EQ(want.size(), 3040u);
    // gzip and bzip2 accept members / streams one after another (as zcat and bzcat do).
    write_bytes(dir + "/two.xyz.gz", ch::gzip(a) + ch::gzip(b));
    EXPECT_EQ(cs::read_xyz(dir + "/two.xyz.gz").xyz, want.xyz);
    write_bytes(dir + "/two.xyz.bz2", ch::bz2_points_a() + ch::bz2_points_b());
    EXPECT_EQ(cs::read_xyz(dir + "/two.xyz.bz2").xyz, (std::vector<float>{1, 2, 3, 4, 5, 6, 7, 8, 9}));
    // The same file under a tight ratio and no floor: refused, naming the file and the allowance.
    cs::InflateLimits tight;
    tight.max_ratio = 2;
    tight.min_allowance_bytes = 0;
    const std::uint64_t packed = ch::gzip(a).size() + ch::gzip(b).size();
    try {
        cs::read_xyz(dir + "/two.xyz.gz", tight);
        ADD_FAILURE() << "inflated past its allowance";
    } catch (const crmap::CapacityError& e) {
        const std::string m = e.what();
        EXPECT_NE(m.find(dir + "/two.xyz.gz"), std::string::npos) << m;
        EXPECT_NE(m.find("more than the " + std::to_string(2 * packed) + " bytes allowed"), std::string::npos) << m;
    }
    // A bomb under limits raised for it is read: the cap, not the format, refused it by default.
    cs::InflateLimits loose;
    loose.min_allowance_bytes = std::uint64_t(32) << 20;
    write_bytes(dir + "/blank.xyz.gz", ch::gzip(std::string(16u << 20, ' ')));
    EXPECT_THROW(cs::read_xyz(dir + "/blank.xyz.gz"), crmap::CapacityError);
    EXPECT_EQ(cs::read_xyz(dir + "/blank.xyz.gz", loose).size(), 0u);
}

TEST(HostileInputs, PcdSizesNearTheWrapAreReadWhenTheBytesArePresent) {
    // Records of 2^20 + 12 bytes (x, y, z and a padding field of COUNT 2^20): the checked products are
    // exact, and the points come back from the offsets the header gives.
    const std::string dir = crmap_test::temp_dir("pcdbig");
    const std::size_t pad = 1u << 20, record = 12 + pad;
    std::string body(2 * record, '\0');
    const float p0[3] = {1.0f, -2.0f, 3.5f}, p1[3] = {4.0f, 5.0f, -6.25f};
    std::memcpy(&body[pad], p0, 12);  // the padding field comes first
    std::memcpy(&body[record + pad], p1, 12);
    write_bytes(dir + "/big.pcd", "FIELDS pad x y z\nSIZE 1 4 4 4\nTYPE U F F F\nCOUNT 1048576 1 1 1\nWIDTH 2\nHEIGHT 1\nDATA binary\n" + body);
    const auto cloud = cs::read_pcd(dir + "/big.pcd");
    EXPECT_EQ(cloud.xyz, (std::vector<float>{1.0f, -2.0f, 3.5f, 4.0f, 5.0f, -6.25f}));
}

TEST(HostileInputs, BtImportHonoursItsVoxelCap) {
    if (!have_octomap()) GTEST_SKIP() << "built without OctoMap";
    const std::string dir = crmap_test::temp_dir("btcap");
    // The smallest honest tree with voxels at full depth: a chain of inner nodes (child 0 of each)
    // from the root down to depth 15, whose last node has eight leaves at depth 16, i.e. 8 voxels.
    std::string stream;
    for (int d = 0; d < 15; ++d) stream += std::string("\x03\x00", 2);  // child 0 has children
    stream += std::string("\x55\x55", 2);                              // eight leaves
    const std::string bt = "# Octomap OcTree binary file\nid OcTree\nsize 24\nres 0.1\ndata\n" + stream;
    write_bytes(dir + "/eight.bt", bt);
    EXPECT_EQ(cs::import_bt(dir + "/eight.bt").num_voxels(), 8u);
    cs::BtImportOptions o;
    o.max_voxels = 7;
    try {
        cs::import_bt(dir + "/eight.bt", o);
        ADD_FAILURE() << "expanded past max_voxels";
    } catch (const crmap::CapacityError& e) {
        EXPECT_NE(std::string(e.what()).find("expand to 8 voxels, more than BtImportOptions::max_voxels = 7"), std::string::npos)
            << e.what();
    }
}

}  // namespace
