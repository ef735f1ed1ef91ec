// Sensors and readers: the stereo model and camera frontends against geometry, image and point-cloud
// decoders against independent encoders written here, the real files, OctoMap .bt round trips, and
// the veiling filter against phantoms injected into a real scan.
#include <gtest/gtest.h>
#include <zlib.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <random>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/filters.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/octomap_io.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::FormatError;
using crmap::Map;
using crmap::PointSpan;
using crmap::Vec3;
using crmap::VoxelState;
namespace cs = crmap::sensors;

void write_bytes(const std::string& path, const std::string& bytes) {
    std::ofstream(path, std::ios::binary | std::ios::trunc).write(bytes.data(), std::streamsize(bytes.size()));
}

std::string data(const std::string& rel) { return crmap_test::data_dir() + "/" + rel; }

#define REQUIRE_DATA(rel)                                                                         \
    if (!crmap_test::exists(data(rel))) GTEST_SKIP() << "real data not found at " << data(rel)

// --- stereo model and frontends ----------------------------------------------------------------

TEST(StereoModel, DepthSigmaGrowsWithTheSquareOfDepth) {
    cs::StereoModel m;
    m.focal_px = 500;
    m.baseline_m = 0.1;
    m.sigma_disparity_px = 0.5;
    EXPECT_DOUBLE_EQ(m.sigma_depth_m(2.0), 4.0 * 0.5 / 50.0);  // r² σ_d / (f b), crm.md §3
    EXPECT_DOUBLE_EQ(m.sigma_depth_m(4.0), 4.0 * m.sigma_depth_m(2.0));
    const crm_ray r = m.return_model(2.0, 0.5, 0.1);
    EXPECT_EQ(r.kind, CRM_RAY_DISPARITY);
    EXPECT_DOUBLE_EQ(r.z, 25.0);               // f b / depth
    EXPECT_DOUBLE_EQ(r.focal_baseline, 100.0);  // f b / cos θ
    m.sigma_disparity_px = 0.0;
    EXPECT_THROW(m.validate(), crmap::ConfigError);
}

// A wall at x = 2.95 (a voxel face) seen by a simulated depth camera looking along +x.
struct WallShot {
    cs::Scene scene;
    cs::SimulatedDepthCamera cam;
    crmap::Pose T;
    cs::StereoModel model;
    WallShot() {
        scene.interior = {{-4.95, -4.95, -4.95}, {2.95, 4.95, 4.95}};
        cam.sigma_disparity_px = 0.2;
        T = cs::look_at({0.0, 0.0, 0.0}, {1.0, 0.0, 0.0});
        model.focal_px = cam.fx;
        model.baseline_m = cam.baseline_m;
        model.sigma_disparity_px = cam.sigma_disparity_px;
        model.max_range_m = cam.max_range_m;
    }
};

TEST(DepthImage, AWallSeenByADepthCameraIsOccupiedAtItsDepth) {
    WallShot w;
    // A prior mean of 0.1: with the uniform prior a return through 30 unknown voxels is explained as
    // spurious (README, "The prior matters") and this wall would take hundreds of frames.
    crmap::MapOptions o;
    o.prior_mean = 0.1;
    Map map(o);
    crmap::Integrator integ(map);
    const cs::PinholeIntrinsics K{w.cam.fx, w.cam.fy, w.cam.cx, w.cam.cy};
    for (int k = 0; k < 30; ++k) {
        const auto depth = w.cam.render(w.scene, w.T, std::uint64_t(k));
        cs::integrate_depth_image(integ, {depth.data(), w.cam.width, w.cam.height, 0}, K, w.T, w.model);
    }
    const double probes[] = {3.0, 0.0, 0.0, 2.0, 0.0, 0.0, 1.0, 0.3, -0.2, 4.0, 0.0, 0.0};
    VoxelState st[4];
    map.state(PointSpan(probes, 4), st);
    EXPECT_EQ(st[0], VoxelState::Occupied);  // the wall's first solid voxel
    EXPECT_EQ(st[1], VoxelState::Free);
    EXPECT_EQ(st[2], VoxelState::Free);
    EXPECT_EQ(st[3], VoxelState::Unknown);  // behind the wall
}

TEST(DepthImage, InvalidPixelsAreSkippedOrCarvedAsAsked) {
    WallShot w;
    const cs::PinholeIntrinsics K{w.cam.fx, w.cam.fy, w.cam.cx, w.cam.cy};
    std::vector<float> depth = w.cam.render(w.scene, w.T, 1);
    depth[0] = 0.0f;
    depth[1] = std::nanf("");
    depth[2] = 100.0f;  // beyond the range: a no-return either way
    Map a, b;
    crmap::Integrator ia(a), ib(b);
    cs::DepthImageOptions skip, carve;
    carve.invalid = cs::InvalidPixels::NoReturn;
    const auto sa = cs::integrate_depth_image(ia, {depth.data(), w.cam.width, w.cam.height, 0}, K, w.T, w.model, skip);
    const auto sb = cs::integrate_depth_image(ib, {depth.data(), w.cam.width, w.cam.height, 0}, K, w.T, w.model, carve);
    EXPECT_EQ(sa.points_skipped, 2u);
    EXPECT_EQ(sa.no_returns, 1u);
    EXPECT_EQ(sb.points_skipped, 0u);
    EXPECT_EQ(sb.no_returns, 3u);
    EXPECT_EQ(sa.rays + 2, sb.rays);
    cs::DepthImageOptions strided;
    strided.stride = 4;
    Map c;
    crmap::Integrator ic(c);
    const auto sc = cs::integrate_depth_image(ic, {depth.data(), w.cam.width, w.cam.height, 0}, K, w.T, w.model, strided);
    EXPECT_EQ(sc.rays + sc.points_skipped, std::size_t((w.cam.width + 3) / 4) * std::size_t((w.cam.height + 3) / 4));
}

TEST(DepthImage, BadArgumentsThrowAndChangeNothing) {
    WallShot w;
    const cs::PinholeIntrinsics K{w.cam.fx, w.cam.fy, w.cam.cx, w.cam.cy};
    const auto depth = w.cam.render(w.scene, w.T, 1);
    Map map;
    crmap::Integrator integ(map);
    cs::integrate_depth_image(integ, {depth.data(), w.cam.width, w.cam.height, 0}, K, w.T, w.model);
    const auto before = crmap_test::snapshot(map);
    cs::DepthImageOptions bad;
    bad.stride = 0;
    EXPECT_THROW(cs::integrate_depth_image(integ, {depth.data(), w.cam.width, w.cam.height, 0}, K, w.T, w.model, bad),
                 crmap::ConfigError);
    EXPECT_THROW(cs::integrate_depth_image(integ, {depth.data(), 0, w.cam.height, 0}, K, w.T, w.model), crmap::ConfigError);
    EXPECT_THROW(cs::integrate_depth_image(integ, {depth.data(), w.cam.width, w.cam.height, 0}, {0.0, 1.0, 0.0, 0.0}, w.T, w.model),
                 crmap::ConfigError);
    crmap::Pose T = w.T;
    T.R[0] = 3.0;
    EXPECT_THROW(cs::integrate_depth_image(integ, {depth.data(), w.cam.width, w.cam.height, 0}, K, T, w.model), crmap::ConfigError);
    EXPECT_TRUE(crmap_test::snapshot(map) == before);
}

TEST(DisparityImage, MiddleburyConventionsEqualTheDepthImage) {
    // A fronto-parallel plane at depth 2 m in a rectified pair with doffs: d = b f / Z − doffs.
    cs::StereoCalibration c;
    c.focal_px = 400.0;
    c.cx = 31.5;
    c.cy = 23.5;
    c.baseline_m = 0.2;
    c.doffs_px = 12.0;
    cs::FloatImage disp;
    disp.width = 64;
    disp.height = 48;
    disp.pixels.assign(64 * 48, float(c.baseline_m * c.focal_px / 2.0 - c.doffs_px));
    disp.pixels[5] = std::numeric_limits<float>::infinity();  // unknown
    cs::StereoModel m;
    m.max_range_m = 5.0;
    Map a, b;
    crmap::Integrator ia(a), ib(b);
    const auto sa = cs::integrate_disparity_image(ia, disp, c, crmap::Pose{}, m);
    std::vector<float> depth(disp.pixels.size());
    for (std::size_t k = 0; k < depth.size(); ++k) {
        const double d = double(disp.pixels[k]) + c.doffs_px;
        depth[k] = std::isfinite(d) ? float(c.baseline_m * c.focal_px / d) : 0.0f;
    }
    cs::StereoModel mf = m;
    mf.focal_px = c.focal_px;
    mf.baseline_m = c.baseline_m;
    cs::integrate_depth_image(ib, {depth.data(), 64, 48, 0}, c.intrinsics(), crmap::Pose{}, mf);
    EXPECT_EQ(sa.points_skipped, 1u);
    EXPECT_TRUE(crmap_test::snapshot(a) == crmap_test::snapshot(b));
    const double on_plane[] = {0.0, 0.0, 2.05};
    float mean;
    a.mean(PointSpan(on_plane, 1), &mean);
    EXPECT_GT(mean, a.prior_mean());
    // A calibration that states its image size holds for that size only; one that states none, for any.
    c.width = 64;
    c.height = 48;
    EXPECT_NO_THROW(cs::integrate_disparity_image(ia, disp, c, crmap::Pose{}, m));
    const auto before = crmap_test::snapshot(a);
    c.width = 128;
    EXPECT_THROW(cs::integrate_disparity_image(ia, disp, c, crmap::Pose{}, m), crmap::ConfigError);
    EXPECT_TRUE(crmap_test::snapshot(a) == before);  // refused, nothing changed
}

// Through the LiDAR model a depth image's max range is a range along each pixel's ray, as for a point
// cloud: a wide camera's corner pixels at a depth below max_range_m but a range beyond it are no-returns,
// and nothing is carved past max_range_m. The counts against the geometry, pixel by pixel.
TEST(Sensors, DepthImageThroughTheLidarModelLimitsRangeNotDepth) {
    const cs::PinholeIntrinsics K{20.0, 20.0, 31.5, 23.5};  // corners at about 65° from the axis
    const int w = 64, h = 48;
    const float depth_m = 4.5f;
    std::vector<float> depth(std::size_t(w * h), depth_m);
    crmap::sensors::LidarModel lidar;
    lidar.max_range_m = 5.0;
    std::size_t beyond = 0;  // pixels whose range depth·|ray| reaches the max range
    for (int v = 0; v < h; ++v)
        for (int u = 0; u < w; ++u) {
            const double x = (u - K.cx) / K.fx, y = (v - K.cy) / K.fy;
            beyond += depth_m * std::sqrt(x * x + y * y + 1.0) >= lidar.max_range_m;
        }
    ASSERT_GT(beyond, std::size_t(w * h / 2));
    ASSERT_LT(beyond, std::size_t(w * h));
    Map map;
    crmap::Integrator integ(map);
    const auto stats = cs::integrate_depth_image(integ, {depth.data(), w, h, 0}, K, crmap::Pose{}, lidar);
    EXPECT_EQ(stats.no_returns, beyond);
    EXPECT_EQ(stats.returns, std::size_t(w * h) - beyond);
    // No voxel lies beyond the max range: a crossed voxel's centre is within its diagonal of the ray.
    const double reach_m = lidar.max_range_m + map.voxel_size_m() * std::sqrt(3.0);
    double farthest_m = 0.0;
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        const Vec3 c = map.center_of(v.index);
        farthest_m = std::max(farthest_m, std::sqrt(c.x * c.x + c.y * c.y + c.z * c.z));
    });
    EXPECT_GT(farthest_m, lidar.max_range_m - map.voxel_size_m());
    EXPECT_LE(farthest_m, reach_m);
}

// --- image decoders against encoders written here -------------------------------------------

std::string be32(std::uint32_t v) {
    return {char(v >> 24), char(v >> 16), char(v >> 8), char(v)};
}

std::string png_chunk(const std::string& type, const std::string& body) {
    const std::string tb = type + body;
    return be32(std::uint32_t(body.size())) + tb + be32(std::uint32_t(crc32(0, reinterpret_cast<const Bytef*>(tb.data()), uInt(tb.size()))));
}

// Encodes 16-bit grey samples with PNG filter `filter` on every row (0 none … 4 Paeth).
std::string encode_png16(const std::vector<std::uint16_t>& px, int w, int h, int filter) {
    std::vector<unsigned char> raw;
    std::vector<unsigned char> prev(std::size_t(w) * 2, 0), cur(std::size_t(w) * 2);
    for (int y = 0; y < h; ++y) {
        for (int x = 0; x < w; ++x) {
            cur[std::size_t(2 * x)] = static_cast<unsigned char>(px[std::size_t(y * w + x)] >> 8);
            cur[std::size_t(2 * x + 1)] = static_cast<unsigned char>(px[std::size_t(y * w + x)] & 0xFF);
        }
        raw.push_back(static_cast<unsigned char>(filter));
        for (std::size_t i = 0; i < cur.size(); ++i) {
            const int a = i >= 2 ? cur[i - 2] : 0, b = y ? prev[i] : 0, c = (y && i >= 2) ? prev[i - 2] : 0;
            int pred = 0;
            if (filter == 1) pred = a;
            if (filter == 2) pred = b;
            if (filter == 3) pred = (a + b) / 2;
            if (filter == 4) {
                const int p = a + b - c, pa = std::abs(p - a), pb = std::abs(p - b), pc = std::abs(p - c);
                pred = (pa <= pb && pa <= pc) ? a : (pb <= pc ? b : c);
            }
            raw.push_back(static_cast<unsigned char>(cur[i] - pred));
        }
        prev = cur;
    }
    uLongf n = compressBound(uLong(raw.size()));
    std::string z(n, '\0');
    compress(reinterpret_cast<Bytef*>(&z[0]), &n, raw.data(), uLong(raw.size()));
    z.resize(n);
    std::string ihdr = be32(std::uint32_t(w)) + be32(std::uint32_t(h)) + std::string("\x10\x00\x00\x00\x00", 5);
    return std::string("\x89PNG\r\n\x1a\n", 8) + png_chunk("IHDR", ihdr) + png_chunk("IDAT", z) + png_chunk("IEND", "");
}

TEST(Png, DecodesEveryFilterTypeAndRejectsCorruption) {
    const std::string dir = crmap_test::temp_dir("png");
    std::mt19937 rng(3);
    const int w = 37, h = 11;
    std::vector<std::uint16_t> px(std::size_t(w * h));
    for (auto& v : px) v = std::uint16_t(rng());
    for (int filter = 0; filter <= 4; ++filter) {
        const std::string path = dir + "/f" + std::to_string(filter) + ".png";
        write_bytes(path, encode_png16(px, w, h, filter));
        const auto img = cs::read_png(path);
        EXPECT_EQ(img.width, w);
        EXPECT_EQ(img.height, h);
        EXPECT_EQ(img.bit_depth, 16);
        EXPECT_EQ(img.samples, px) << "filter " << filter;
    }
    std::string bytes = encode_png16(px, w, h, 4);
    std::string bad = bytes;
    bad[40] = char(bad[40] ^ 1);
    write_bytes(dir + "/bad.png", bad);
    EXPECT_THROW(cs::read_png(dir + "/bad.png"), FormatError);
    write_bytes(dir + "/short.png", bytes.substr(0, bytes.size() / 2));
    EXPECT_THROW(cs::read_png(dir + "/short.png"), FormatError);
    write_bytes(dir + "/text.png", "hello");
    EXPECT_THROW(cs::read_png(dir + "/text.png"), FormatError);
    EXPECT_THROW(cs::read_png(dir + "/missing.png"), crmap::IoError);
}

TEST(Pfm, ReadsBothByteOrdersBottomRowFirst) {
    const std::string dir = crmap_test::temp_dir("pfm");
    for (bool little : {true, false}) {
        std::string b = "Pf\n3 2\n" + std::string(little ? "-1.0" : "1.0") + "\n";
        const float rows[2][3] = {{1, 2, 3}, {4, 5, std::numeric_limits<float>::infinity()}};  // stored bottom row first
        for (const auto& row : rows)
            for (float v : row) {
                unsigned char q[4];
                std::memcpy(q, &v, 4);  // this machine is little-endian
                if (!little) std::swap(q[0], q[3]), std::swap(q[1], q[2]);
                b.append(reinterpret_cast<const char*>(q), 4);
            }
        write_bytes(dir + "/x.pfm", b);
        const auto img = cs::read_pfm(dir + "/x.pfm");
        EXPECT_EQ(img.at(0, 1), 1.0f);  // the first stored row is the bottom one
        EXPECT_EQ(img.at(1, 0), 5.0f);
        EXPECT_TRUE(std::isinf(img.at(2, 0)));
        write_bytes(dir + "/t.pfm", b.substr(0, b.size() - 3));
        EXPECT_THROW(cs::read_pfm(dir + "/t.pfm"), FormatError);
    }
}

TEST(Pcd, BinaryCompressedAndMalformedHeaders) {
    const std::string dir = crmap_test::temp_dir("pcd");
    // Two points, fields x y z as float: SoA data x0 x1 y0 y1 z0 z1 (24 bytes), LZF-coded as a literal
    // run of 8 bytes, a back reference repeating them (x1 = y0 = … here) and a final literal.
    const float soa[6] = {1.5f, 2.5f, 1.5f, 2.5f, -3.0f, 4.0f};
    std::string raw(reinterpret_cast<const char*>(soa), 24);
    std::string lzf;
    lzf += char(7);  // literal run of 8 bytes
    lzf += raw.substr(0, 8);
    lzf += char((6 << 5) | 0);  // back reference: length 6 + 2 = 8, distance 7 + 1 = 8
    lzf += char(7);
    lzf += char(7);  // literal run of 8 bytes
    lzf += raw.substr(16, 8);
    std::string file = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary_compressed\n";
    const std::uint32_t sizes[2] = {std::uint32_t(lzf.size()), 24};
    file.append(reinterpret_cast<const char*>(sizes), 8);
    file += lzf;
    write_bytes(dir + "/c.pcd", file);
    const auto cloud = cs::read_pcd(dir + "/c.pcd");
    ASSERT_EQ(cloud.size(), 2u);
    EXPECT_EQ(cloud.xyz, (std::vector<float>{1.5f, 1.5f, -3.0f, 2.5f, 2.5f, 4.0f}));
    write_bytes(dir + "/h.pcd", "VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n");
    try {
        cs::read_pcd(dir + "/h.pcd");
        ADD_FAILURE();
    } catch (const FormatError& e) {
        EXPECT_NE(std::string(e.what()).find("no 'z' field"), std::string::npos) << e.what();
    }
    write_bytes(dir + "/a.pcd", "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nPOINTS 2\nDATA ascii\n1 2 3\n4 five 6\n");
    try {
        cs::read_pcd(dir + "/a.pcd");
        ADD_FAILURE();
    } catch (const FormatError& e) {
        EXPECT_NE(std::string(e.what()).find(":8:"), std::string::npos) << e.what();  // file:line
    }
    // A binary header's bytes are quoted as \xNN, not printed raw, and a long token is cut.
    write_bytes(dir + "/b.pcd", std::string("VERSION 0.7\nK\xffy&\x01\nFIELDS x y z\n", 30));
    try {
        cs::read_pcd(dir + "/b.pcd");
        ADD_FAILURE();
    } catch (const FormatError& e) {
        EXPECT_NE(std::string(e.what()).find("b.pcd:2: unknown header key 'K\\xffy&\\x01'"), std::string::npos) << e.what();
    }
    write_bytes(dir + "/l.pcd", "VERSION 0.7\n" + std::string(1000, 'Q') + "\n");
    try {
        cs::read_pcd(dir + "/l.pcd");
        ADD_FAILURE();
    } catch (const FormatError& e) {
        EXPECT_NE(std::string(e.what()).find("'" + std::string(64, 'Q') + "...'"), std::string::npos) << e.what();
    }
}

TEST(Regression, FuzzedCalibrationWithAHugeHeightIsAFormatError) {
    // fuzz_calib found that an integer field too large for int was cast with undefined behaviour.
    const std::string dir = crmap_test::temp_dir("calib");
    write_bytes(dir + "/calib.txt", "cam0=[1 0 1; 0 1 1; 0 0 1]\ndoffs=1\nbaseline=100\nheight= 48888888888888888888888888881\n");
    EXPECT_THROW(cs::StereoCalibration::read_middlebury(dir + "/calib.txt"), FormatError);
    write_bytes(dir + "/calib.txt", "cam0=[1 0 1; 0 1 1; 0 0 1]\ndoffs=1\nbaseline=100\nndisp=-3\n");
    EXPECT_THROW(cs::StereoCalibration::read_middlebury(dir + "/calib.txt"), FormatError);
}

TEST(Regression, FuzzedBtWithEndlessNestingIsAFormatError) {
    // fuzz_bt overflowed OctoMap's recursive reader with a stream of nodes that all have children;
    // crmap now walks the stream itself, bounded by the tree's 16 levels, before OctoMap sees it.
    const std::string dir = crmap_test::temp_dir("btfuzz");
    std::string bt = "# Octomap OcTree binary file\nid OcTree\nsize 100000\nres 0.1\ndata\n";
    for (int k = 0; k < 5000; ++k) bt += "\xff\xff";
    write_bytes(dir + "/deep.bt", bt);
    try {
        cs::import_bt(dir + "/deep.bt");
        ADD_FAILURE() << "accepted";
    } catch (const FormatError& e) {
        EXPECT_NE(std::string(e.what()).find("16 levels"), std::string::npos) << e.what();
    } catch (const crmap::BackendError&) {
        GTEST_SKIP() << "built without OctoMap";
    }
}

// --- the real files -----------------------------------------------------------------------------

TEST(RealData, ScanGraphAndXyz) {
    REQUIRE_DATA("octomap_fixtures");
    const auto nodes = cs::read_scan_graph(data("octomap_fixtures/spherical_scan.graph"));
    ASSERT_EQ(nodes.size(), 1u);
    EXPECT_EQ(nodes[0].points_sensor.size(), 10201u);
    EXPECT_DOUBLE_EQ(nodes[0].T_world_sensor.t.x, 1.0);
    EXPECT_EQ(cs::read_xyz(data("octomap_fixtures/scan.dat.bz2")).size(), 88206u);  // the data README's count
    // A truncated graph names the byte where it ends.
    std::ifstream in(data("octomap_fixtures/spherical_scan.graph"), std::ios::binary);
    std::string b((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    const std::string dir = crmap_test::temp_dir("graph");
    write_bytes(dir + "/t.graph", b.substr(0, 5000));
    EXPECT_THROW(cs::read_scan_graph(dir + "/t.graph"), FormatError);
}

TEST(RealData, CarmenLogs) {
    REQUIRE_DATA("laser2d_carmen");
    const auto intel = cs::read_carmen(data("laser2d_carmen/intel-corrected.log.gz"));
    const auto fr079 = cs::read_carmen(data("laser2d_carmen/freiburg-079-corrected.log.gz"));
    EXPECT_EQ(intel.size(), 910u);  // the data README's counts
    EXPECT_EQ(intel[0].ranges_m.size(), 180u);
    EXPECT_EQ(fr079.size(), 4791u);
    EXPECT_EQ(fr079[0].ranges_m.size(), 360u);
    const auto pts = intel[0].points_world(81.0, 40.0);
    EXPECT_EQ(pts.size(), 3 * 180u);
    EXPECT_EQ(pts[2], 0.0);  // the plane z = 0
    // Every reading at the lasers' no-return value is a no-return ray of the logs' model, whatever the
    // rounding of its world point (placed exactly at the max range, about 7 % of them read as returns).
    const cs::LidarModel lidar = cs::CarmenScan::lidar_model();
    for (const auto* log : {&intel, &fr079}) {
        std::size_t no_return_readings = 0, no_return_rays = 0, returns_at_max = 0;
        for (const cs::CarmenScan& scan : *log) {
            const auto world = scan.points_world(cs::CarmenScan::kNoReturnAtM, lidar.max_range_m);
            const auto rays = cs::lidar_rays(lidar, crmap::PointSpan(world.data(), world.size() / 3), scan.origin_world(), 0.1, nullptr);
            ASSERT_EQ(rays.size(), scan.ranges_m.size());
            for (std::size_t n = 0; n < rays.size(); ++n) {
                const bool no_return = scan.ranges_m[n] >= cs::CarmenScan::kNoReturnAtM;
                no_return_readings += no_return;
                no_return_rays += rays[n].model.kind == CRM_RAY_NO_RETURN;
                returns_at_max += no_return && rays[n].model.kind != CRM_RAY_NO_RETURN;
            }
        }
        EXPECT_GT(no_return_readings, 1000u);  // both logs have thousands (4,172 Intel, 36,004 fr079)
        EXPECT_EQ(returns_at_max, 0u);
        EXPECT_EQ(no_return_rays, no_return_readings);  // every other reading is under 40 m (25.4 and 36.6 at most)
    }
    EXPECT_THROW(intel[0].points_world(81.0, -5.0), crmap::ConfigError);
    EXPECT_THROW(intel[0].points_world(81.0, std::nan("")), crmap::ConfigError);
    EXPECT_THROW(intel[0].points_world(-1.0, 40.0), crmap::ConfigError);
    EXPECT_EQ(intel[0].points_world(std::numeric_limits<double>::infinity(), 40.0).size(), 3 * 180u);
    const std::string dir = crmap_test::temp_dir("carmen");
    write_bytes(dir + "/x.log", "# comment\nFLASER 180 1 2 3\n");
    try {
        cs::read_carmen(dir + "/x.log");
        ADD_FAILURE();
    } catch (const FormatError& e) {
        EXPECT_NE(std::string(e.what()).find("x.log:2"), std::string::npos) << e.what();
    }
}

TEST(RealData, TumAndMiddlebury) {
    REQUIRE_DATA("rgbd_tum_fr2_pioneer");
    const auto tum = cs::TumSequence::open(data("rgbd_tum_fr2_pioneer"));
    EXPECT_EQ(tum.frames.size(), 10u);
    const auto depth = tum.depth_m(0);
    EXPECT_EQ(depth.width, 640);
    EXPECT_EQ(depth.height, 480);
    const auto mb = cs::MiddleburyScene::open(data("stereo_middlebury/Adirondack"));
    EXPECT_DOUBLE_EQ(mb.calib.focal_px, 1038.018);
    EXPECT_DOUBLE_EQ(mb.calib.baseline_m, 0.176252);
    EXPECT_DOUBLE_EQ(mb.calib.doffs_px, 53.271);
    EXPECT_EQ(mb.disparity_gt.width, mb.calib.width);
}

TEST(RealData, BtExportOpensInOctoMapAndImportRestoresTheStates) {
    REQUIRE_DATA("octomap_fixtures");
    Map imported;
    try {
        imported = cs::import_bt(data("octomap_fixtures/geb079.bt"));
    } catch (const crmap::BackendError& e) {
        GTEST_SKIP() << e.what();
    }
    EXPECT_DOUBLE_EQ(imported.voxel_size_m(), 0.08);
    EXPECT_GT(imported.num_voxels(), 100000u);
    const std::string dir = crmap_test::temp_dir("bt");
    testing::internal::CaptureStderr();
    const auto stats = cs::export_bt(imported, dir + "/back.bt");
    EXPECT_EQ(testing::internal::GetCapturedStderr(), "");  // the library never prints (OctoMap's writeBinary does)
    EXPECT_EQ(stats.occupied + stats.free, imported.num_voxels());
    // OctoMap's own file again, byte for byte: the fixture holds only voxels of known state at the clamping
    // thresholds, which is what an export writes.
    auto bytes_of = [](const std::string& path) {
        std::ifstream in(path, std::ios::binary);
        return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    };
    EXPECT_EQ(bytes_of(dir + "/back.bt"), bytes_of(data("octomap_fixtures/geb079.bt")));
    const Map again = cs::import_bt(dir + "/back.bt");
    std::size_t same = 0, total = 0;
    imported.for_each_voxel([&](const crmap::VoxelView& v) {
        const Vec3 c = again.center_of(v.index);
        VoxelState s;
        again.state(PointSpan(&c.x, 1), &s);
        same += s == imported.classify(v.belief, v.std, imported.options().state);
        ++total;
    });
    EXPECT_EQ(same, total);
    write_bytes(dir + "/bad.bt", "# Octomap OcTree binary file\nid OcTree\nsize 10\nres 0.1\ndata\n\x03");
    EXPECT_THROW(cs::import_bt(dir + "/bad.bt"), FormatError);
}

TEST(VeilingFilter, RemovesPhantomsInjectedIntoARealScan) {
    REQUIRE_DATA("lidar3d_hku1");
    const auto seq = cs::HkuSequence::open(data("lidar3d_hku1"));
    const auto cloud = cs::read_pcd(seq[5].scan_path);
    std::vector<double> pts(cloud.xyz.begin(), cloud.xyz.end());
    const std::size_t real = pts.size() / 3;
    // Measured on keyframe 5: 117 of the 150 phantoms flagged (78 %), and 95 of 4,831 recorded points
    // (2 %). The phantoms it misses sit within a jump's range of one of the surfaces; the recorded points
    // it flags include floor seen at grazing angles. Bounds: 75 % and 5 %.
    // Depth edges of the real scan: angular neighbours (within 0.5°) more than 0.5 m apart in range.
    // Behind each, a mixed pixel: a point between the two surfaces on the nearer point's line of sight
    // nudged a quarter of the way towards the farther one, as a beam straddling the edge reports.
    std::vector<std::size_t> order(real);
    for (std::size_t k = 0; k < real; ++k) order[k] = k;
    std::size_t injected = 0;
    std::mt19937 rng(2);
    for (std::size_t a = 0; a < real && injected < 150; ++a) {
        for (std::size_t b = 0; b < real; ++b) {
            const Vec3 p{pts[3 * a], pts[3 * a + 1], pts[3 * a + 2]}, q{pts[3 * b], pts[3 * b + 1], pts[3 * b + 2]};
            const double rp = std::sqrt(p.x * p.x + p.y * p.y + p.z * p.z), rq = std::sqrt(q.x * q.x + q.y * q.y + q.z * q.z);
            if (rq < rp + 0.5) continue;
            const double cosang = (p.x * q.x + p.y * q.y + p.z * q.z) / (rp * rq);
            if (cosang < std::cos(0.5 * M_PI / 180.0)) continue;
            const double t = std::uniform_real_distribution<double>(0.3, 0.7)(rng);
            const double r = rp + t * (rq - rp);
            const Vec3 dir{(0.75 * p.x / rp + 0.25 * q.x / rq), (0.75 * p.y / rp + 0.25 * q.y / rq), (0.75 * p.z / rp + 0.25 * q.z / rq)};
            const double n = std::sqrt(dir.x * dir.x + dir.y * dir.y + dir.z * dir.z);
            pts.insert(pts.end(), {r * dir.x / n, r * dir.y / n, r * dir.z / n});
            ++injected;
            break;
        }
    }
    ASSERT_GT(injected, 50u);
    const auto flags = cs::find_veiling_points(PointSpan(pts.data(), pts.size() / 3));
    std::size_t real_flagged = 0, phantom_flagged = 0;
    for (std::size_t k = 0; k < flags.size(); ++k) (k < real ? real_flagged : phantom_flagged) += flags[k];
    EXPECT_GE(double(phantom_flagged), 0.75 * double(injected)) << phantom_flagged << " of " << injected;
    std::printf("veiling filter: %zu of %zu injected phantoms and %zu of %zu recorded points flagged\n", phantom_flagged, injected,
                real_flagged, real);
    EXPECT_LE(double(real_flagged), 0.05 * double(real)) << real_flagged << " of " << real;
}

}  // namespace
