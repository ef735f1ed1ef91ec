// The PCL adapters (crmap/sensors/pcl.h) against crmap's own entry points, the PLY / PCD exports read
// back through PCL's readers, the viridis map against matplotlib's published colours, read_ply against
// files written here, and `crmap export`. Built only with PCL (CRMAP_HAVE_PCL).
#include <gtest/gtest.h>
#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>

#include <sys/resource.h>

#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <sstream>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/export.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/pcl.h"
#include "test_support.h"

namespace {

using crmap::Map;
using crmap::Pose;
using crmap::Vec3;
namespace cs = crmap::sensors;

// A point type whose x, y, z are not the first three floats (and are doubles): the adapters copy it.
struct TailXyz {
    float intensity;
    double x, y, z;
};

static_assert(cs::cloud_read_in_place_v<pcl::PointXYZ>, "PointXYZ: x y z pad, 4 floats");
static_assert(cs::cloud_read_in_place_v<pcl::PointXYZI>, "PointXYZI: 8 floats");
static_assert(cs::cloud_read_in_place_v<pcl::PointXYZRGB>, "PointXYZRGB: 8 floats");
static_assert(cs::cloud_read_in_place_v<pcl::PointNormal>, "PointNormal: 12 floats");
static_assert(!cs::cloud_read_in_place_v<TailXyz>, "x, y, z elsewhere: copied");

// A wall of points 2 m ahead of the sensor (sensor frame), 41 × 21 points.
template <class PointT>
pcl::PointCloud<PointT> wall_cloud() {
    pcl::PointCloud<PointT> cloud;
    for (int i = -20; i <= 20; ++i)
        for (int k = -10; k <= 10; ++k) {
            PointT p;
            p.x = 2.0f;
            p.y = 0.025f * float(i);
            p.z = 0.025f * float(k);
            cloud.points.push_back(p);
        }
    cloud.width = std::uint32_t(cloud.points.size());
    cloud.height = 1;
    return cloud;
}

std::vector<double> xyz_of(const pcl::PointCloud<pcl::PointXYZ>& cloud) {
    std::vector<double> xyz;
    for (const auto& p : cloud.points) xyz.insert(xyz.end(), {double(p.x), double(p.y), double(p.z)});
    return xyz;
}

crmap::sensors::LidarModel lidar() {
    cs::LidarModel l;
    l.sigma_m = 0.02;
    return l;
}

Pose pose_z(double yaw, const Vec3& t) {
    Pose T;
    T.R = {std::cos(yaw), -std::sin(yaw), 0.0, std::sin(yaw), std::cos(yaw), 0.0, 0.0, 0.0, 1.0};
    T.t = t;
    return T;
}

crmap::Integrator sequential(Map& map) {
    crmap::IntegratorOptions o;
    o.backend = crmap::Backend::Sequential;
    return crmap::Integrator(map, o);
}

TEST(Pcl, PointSpanViewsTheCloudsOwnMemory) {
    const auto cloud = wall_cloud<pcl::PointXYZI>();
    const crmap::PointSpan span = cs::point_span(cloud);
    ASSERT_EQ(span.size(), cloud.size());
    for (std::size_t i = 0; i < cloud.size(); ++i) {
        EXPECT_EQ(span[i].x, double(cloud.points[i].x));
        EXPECT_EQ(span[i].y, double(cloud.points[i].y));
        EXPECT_EQ(span[i].z, double(cloud.points[i].z));
    }
}

// integrate_cloud is integrate_scan on the same points: the maps agree bit for bit (sequential backend),
// for a type read in place, a type copied, and with a cloud whose viewpoint is set but ignored.
TEST(Pcl, IntegrateCloudEqualsIntegrateScan) {
    const auto xyz = wall_cloud<pcl::PointXYZ>();
    const std::vector<double> packed = xyz_of(xyz);
    const Pose T = pose_z(0.3, {0.5, -1.0, 1.0});
    Map reference;
    auto ri = sequential(reference);
    cs::integrate_scan(ri, crmap::PointSpan(packed.data(), packed.size() / 3), T, lidar());

    Map in_place;
    auto ii = sequential(in_place);
    auto ignored = xyz;
    ignored.sensor_origin_ = Eigen::Vector4f(5, 5, 5, 0);
    const auto stats = cs::integrate_cloud(ii, ignored, T, lidar());
    EXPECT_EQ(stats.rays, xyz.size());
    EXPECT_TRUE(crmap_test::snapshot(in_place) == crmap_test::snapshot(reference));

    pcl::PointCloud<TailXyz> tail;
    for (const auto& p : xyz.points) tail.points.push_back({7.0f, double(p.x), double(p.y), double(p.z)});
    Map copied;
    auto ci = sequential(copied);
    cs::integrate_cloud(ci, tail, T, lidar());
    EXPECT_TRUE(crmap_test::snapshot(copied) == crmap_test::snapshot(reference));
}

// SensorPose: the scan is taken at T_world_cloud · T_cloud_sensor, composed here by hand. A half turn
// about z is exact in a float quaternion (w 0, z 1), so the maps agree bit for bit.
TEST(Pcl, SensorPoseViewpointComposesWithTheCloudFrame) {
    auto cloud = wall_cloud<pcl::PointXYZ>();
    cloud.sensor_orientation_ = Eigen::Quaternionf(0.0f, 0.0f, 0.0f, 1.0f);  // w, x, y, z: Rz(180°)
    cloud.sensor_origin_ = Eigen::Vector4f(1.0f, 2.0f, 0.5f, 0.0f);
    const Pose T_world_cloud = pose_z(0.0, {0.0, 0.0, 1.0});
    // T_world_sensor = translate(0, 0, 1) · [Rz(180°) | (1, 2, 0.5)]: R = diag(−1, −1, 1), t = (1, 2, 1.5).
    Pose T_world_sensor;
    T_world_sensor.R = {-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0};
    T_world_sensor.t = {1.0, 2.0, 1.5};
    Map reference, viewed;
    auto ri = sequential(reference);
    auto vi = sequential(viewed);
    const std::vector<double> packed = xyz_of(cloud);
    for (int scan = 0; scan < 5; ++scan) {
        cs::integrate_scan(ri, crmap::PointSpan(packed.data(), packed.size() / 3), T_world_sensor, lidar());
        cs::integrate_cloud(vi, cloud, T_world_cloud, lidar(), cs::CloudViewpoint::SensorPose);
    }
    EXPECT_TRUE(crmap_test::snapshot(viewed) == crmap_test::snapshot(reference));
    // The wall, 2 m along the sensor's x axis, stands at world x = 1 − 2 = −1.
    const double probe[] = {-1.0, 2.0, 1.5, 0.0, 2.0, 1.5};
    crmap::VoxelState s[2];
    viewed.state(crmap::PointSpan(probe, 2), s);
    EXPECT_EQ(s[0], crmap::VoxelState::Occupied);
    EXPECT_EQ(s[1], crmap::VoxelState::Free);
}

// SensorOrigin: world points seen from sensor_origin_, as integrate_points takes them.
TEST(Pcl, SensorOriginViewpointIsIntegratePointsFromThatOrigin) {
    auto cloud = wall_cloud<pcl::PointXYZ>();
    cloud.sensor_origin_ = Eigen::Vector4f(0.25f, 0.5f, 0.0f, 0.0f);
    const std::vector<double> packed = xyz_of(cloud);
    Map reference, viewed, moved, moved_reference;
    auto ri = sequential(reference);
    auto vi = sequential(viewed);
    cs::integrate_points(ri, crmap::PointSpan(packed.data(), packed.size() / 3), {0.25, 0.5, 0.0}, lidar());
    cs::integrate_cloud(vi, cloud, Pose{}, lidar(), cs::CloudViewpoint::SensorOrigin);
    EXPECT_TRUE(crmap_test::snapshot(viewed) == crmap_test::snapshot(reference));
    // With a cloud frame 1 m up: every point and the origin move with it.
    auto mi = sequential(moved);
    auto mri = sequential(moved_reference);
    std::vector<double> up = packed;
    for (std::size_t k = 2; k < up.size(); k += 3) up[k] += 1.0;
    cs::integrate_points(mri, crmap::PointSpan(up.data(), up.size() / 3), {0.25, 0.5, 1.0}, lidar());
    cs::integrate_cloud(mi, cloud, pose_z(0.0, {0.0, 0.0, 1.0}), lidar(), cs::CloudViewpoint::SensorOrigin);
    EXPECT_TRUE(crmap_test::snapshot(moved) == crmap_test::snapshot(moved_reference));
}

TEST(Pcl, NonFinitePointsAreSkippedAndBadViewpointsRefused) {
    auto cloud = wall_cloud<pcl::PointXYZ>();
    cloud.points[3].x = std::numeric_limits<float>::quiet_NaN();
    cloud.points[7].z = std::numeric_limits<float>::infinity();
    cloud.is_dense = false;
    Map map;
    auto integ = sequential(map);
    const auto stats = cs::integrate_cloud(integ, cloud, Pose{}, lidar());
    EXPECT_EQ(stats.points_skipped, 2u);
    EXPECT_EQ(stats.rays, cloud.size() - 2);
    const std::size_t before = map.num_voxels();
    cloud.sensor_orientation_ = Eigen::Quaternionf(0, 0, 0, 0);
    EXPECT_THROW(cs::integrate_cloud(integ, cloud, Pose{}, lidar(), cs::CloudViewpoint::SensorPose), crmap::ConfigError);
    EXPECT_THROW(cs::integrate_cloud(integ, cloud, Pose{}, lidar(), cs::CloudViewpoint(7)), crmap::ConfigError);  // not a viewpoint
    EXPECT_EQ(map.num_voxels(), before);  // nothing changed
}

Map scanned_map() {
    Map map;
    auto integ = sequential(map);
    const auto cloud = wall_cloud<pcl::PointXYZ>();
    for (int k = 0; k < 5; ++k) cs::integrate_cloud(integ, cloud, pose_z(0.0, {0.0, 0.0, 1.0}), lidar());
    return map;
}

// The exported cloud is the map: one point per stored voxel at its centre, with the map's own mean,
// std and state there; Known keeps exactly the voxels whose state is not Unknown.
TEST(Pcl, ToPclCloudIsTheMapsVoxels) {
    const Map map = scanned_map();
    cs::ExportStats all_stats, known_stats;
    const auto all = cs::to_pcl_cloud(map, {}, &all_stats);
    ASSERT_EQ(all.size(), map.num_voxels());
    EXPECT_EQ(all_stats.points, map.num_voxels());
    std::size_t unknown = 0;
    for (const auto& p : all.points) {
        const double c[] = {p.x, p.y, p.z};
        float mean, std;
        crmap::VoxelState state;
        map.mean(crmap::PointSpan(c, 1), &mean);
        map.std(crmap::PointSpan(c, 1), &std);
        map.state(crmap::PointSpan(c, 1), &state);
        ASSERT_EQ(p.mean, mean);
        ASSERT_EQ(p.std, std);
        ASSERT_EQ(p.state, std::uint8_t(state));
        ASSERT_GE(p.mean, 0.0f);
        ASSERT_LE(p.mean, 1.0f);
        unknown += state == crmap::VoxelState::Unknown;
    }
    ASSERT_GT(unknown, 0u);
    cs::ExportOptions known;
    known.voxels = cs::ExportVoxels::Known;
    const auto kept = cs::to_pcl_cloud(map, known, &known_stats);
    EXPECT_EQ(kept.size(), map.num_voxels() - unknown);
    EXPECT_EQ(known_stats.skipped, unknown);
    for (const auto& p : kept.points) EXPECT_NE(p.state, std::uint8_t(crmap::VoxelState::Unknown));
}

std::string slurp(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
}

// export_pcd writes the fields x y z mean std state; PCL's reader gives the same cloud back.
TEST(Pcl, ExportPcdReadsBackThroughPcl) {
    const Map map = scanned_map();
    const std::string dir = crmap_test::temp_dir("pclpcd");
    const auto stats = cs::export_pcd(map, dir + "/map.pcd");
    EXPECT_EQ(stats.points, map.num_voxels());
    const std::string text = slurp(dir + "/map.pcd");
    EXPECT_NE(text.find("FIELDS x y z mean std state\n"), std::string::npos) << text.substr(0, 200);
    EXPECT_NE(text.find("DATA binary\n"), std::string::npos);
    pcl::PointCloud<crmap::PointCrm> back;
    ASSERT_EQ(pcl::io::loadPCDFile(dir + "/map.pcd", back), 0);
    const auto expect = cs::to_pcl_cloud(map);
    ASSERT_EQ(back.size(), expect.size());
    for (std::size_t i = 0; i < back.size(); ++i) {
        EXPECT_EQ(back.points[i].x, expect.points[i].x);
        EXPECT_EQ(back.points[i].mean, expect.points[i].mean);
        EXPECT_EQ(back.points[i].std, expect.points[i].std);
        EXPECT_EQ(back.points[i].state, expect.points[i].state);
    }
    // crmap's own PCD reader reads PCL's file too.
    EXPECT_EQ(cs::read_pcd(dir + "/map.pcd").size(), map.num_voxels());
}

// export_ply: binary PLY with red green blue (viridis of mean or std / prior std), mean and std.
TEST(Pcl, ExportPlyColoursByMeanOrStd) {
    const Map map = scanned_map();
    const std::string dir = crmap_test::temp_dir("pclply");
    for (const cs::ExportColor color : {cs::ExportColor::Mean, cs::ExportColor::Std}) {
        cs::ExportOptions o;
        o.color = color;
        const std::string path = dir + "/map_" + cs::to_string(color) + ".ply";
        EXPECT_EQ(cs::export_ply(map, path, o).points, map.num_voxels());
        const std::string text = slurp(path);
        const std::string header = text.substr(0, text.find("end_header"));
        for (const char* line : {"format binary_little_endian 1.0", "element vertex ", "property float x", "property uchar red",
                                 "property uchar green", "property uchar blue", "property float mean", "property float std"})
            EXPECT_NE(header.find(line), std::string::npos) << line << " in\n" << header;
        EXPECT_EQ(header.find("camera"), std::string::npos) << header;
        EXPECT_EQ(header.find("element face"), std::string::npos) << header;  // PCL's empty one, made a comment
        pcl::PointCloud<crmap::PointCrmRgb> back;
        ASSERT_EQ(pcl::io::loadPLYFile(path, back), 0);
        ASSERT_EQ(back.size(), map.num_voxels());
        for (const auto& p : back.points) {
            const double t = color == cs::ExportColor::Mean ? double(p.mean) : std::min(1.0, double(p.std) / double(map.prior_std()));
            const auto rgb = cs::viridis_rgb(t);
            ASSERT_EQ(p.r, rgb[0]);
            ASSERT_EQ(p.g, rgb[1]);
            ASSERT_EQ(p.b, rgb[2]);
        }
        // read_ply (pcl::io) gives the voxel centres back.
        const auto xyz = cs::read_ply(path);
        ASSERT_EQ(xyz.size(), back.size());
        EXPECT_EQ(xyz.xyz[0], back.points[0].x);
    }
}

// A map with no voxels to export (empty, or none known) is a file of no vertices with the usual header,
// read back as no points, as export_pcd's is (PCL's PLY writer refuses an empty cloud).
TEST(Pcl, ExportsOfNoVoxelsAreFilesOfNoPoints) {
    const std::string dir = crmap_test::temp_dir("pclempty");
    const Map empty;
    const Map full = scanned_map();
    EXPECT_EQ(cs::export_ply(empty, dir + "/e.ply").points, 0u);
    EXPECT_EQ(cs::read_ply(dir + "/e.ply").size(), 0u);
    // The same properties as a map's export, no vertices.
    const std::string text = slurp(dir + "/e.ply"), full_text = (cs::export_ply(full, dir + "/f.ply"), slurp(dir + "/f.ply"));
    auto property_lines = [](const std::string& t) {
        std::string out;
        std::istringstream in(t.substr(0, t.find("end_header")));
        for (std::string line; std::getline(in, line);)
            if (line.rfind("property ", 0) == 0 || line.rfind("format ", 0) == 0) out += line + "\n";
        return out;
    };
    EXPECT_EQ(property_lines(text), property_lines(full_text));
    EXPECT_NE(text.find("\nelement vertex 0\n"), std::string::npos) << text;
    EXPECT_EQ(text.size(), text.find("end_header\n") + 11);
    EXPECT_EQ(cs::export_pcd(empty, dir + "/e.pcd").points, 0u);
    EXPECT_EQ(cs::read_pcd(dir + "/e.pcd").size(), 0u);
}

// A failed export leaves the previous file and no temporary; a successful one replaces it whole.
TEST(Pcl, ExportsAreAtomic) {
    const Map map = scanned_map();
    EXPECT_THROW(cs::export_pcd(map, "/nonexistent-dir-crmap/map.pcd"), crmap::IoError);
    EXPECT_THROW(cs::export_ply(map, "/nonexistent-dir-crmap/map.ply"), crmap::IoError);
    const std::string dir = crmap_test::temp_dir("pclatomic");
    const std::string path = dir + "/map.pcd";
    std::ofstream(path) << "old";
    cs::export_pcd(map, path);
    EXPECT_EQ(cs::read_pcd(path).size(), map.num_voxels());
    const std::string command = "ls " + dir + " | grep -c tmp > /dev/null";
    EXPECT_NE(std::system(command.c_str()), 0) << "a temporary was left in " << dir;

    // A full disk (here: a file-size limit, whose writes fail as a full disk's do): PCL's writers do not
    // see the failed writes, so the truncated file used to be renamed over the old one and reported
    // written. Now an IoError, the old file intact, no temporary left.
    for (const bool ply : {true, false}) {
        const std::string target = dir + (ply ? "/full.ply" : "/full.pcd");
        std::ofstream(target) << "old";
        struct rlimit saved {};
        ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &saved), 0);
        const auto old_handler = std::signal(SIGXFSZ, SIG_IGN);  // a write past the limit fails (EFBIG)
        struct rlimit small = saved;
        small.rlim_cur = 4096;  // the map's export takes tens of kB
        ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &small), 0);
        bool refused = false;
        try {
            if (ply)
                cs::export_ply(map, target);
            else
                cs::export_pcd(map, target);
        } catch (const crmap::IoError&) {
            refused = true;
        }
        setrlimit(RLIMIT_FSIZE, &saved);
        std::signal(SIGXFSZ, old_handler);
        EXPECT_TRUE(refused) << target;
        std::ifstream in(target);
        std::string content((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
        EXPECT_EQ(content, "old") << target;
        EXPECT_NE(std::system(command.c_str()), 0) << "a temporary was left in " << dir;
    }
}

// viridis against matplotlib's published end and middle colours (#440154, #21918c, #fde725); the
// 17-entry table is within 6/255 of matplotlib's 256 entries.
TEST(Pcl, ViridisMatchesMatplotlib) {
    auto near = [](std::array<std::uint8_t, 3> got, std::array<int, 3> want) {
        for (int c = 0; c < 3; ++c) EXPECT_LE(std::abs(int(got[std::size_t(c)]) - want[std::size_t(c)]), 6) << c;
    };
    near(cs::viridis_rgb(0.0), {0x44, 0x01, 0x54});
    near(cs::viridis_rgb(0.5), {0x21, 0x91, 0x8c});
    near(cs::viridis_rgb(1.0), {0xfd, 0xe7, 0x25});
    EXPECT_EQ(cs::viridis_rgb(-1.0), cs::viridis_rgb(0.0));
    EXPECT_EQ(cs::viridis_rgb(std::nan("")), cs::viridis_rgb(0.0));
    EXPECT_EQ(cs::viridis_rgb(7.0), cs::viridis_rgb(1.0));
    EXPECT_EQ(cs::export_color_position(cs::ExportColor::Std, 0.5f, 0.4f, 0.2f), 1.0);  // clamped at the prior σ
    EXPECT_DOUBLE_EQ(cs::export_color_position(cs::ExportColor::Std, 0.5f, 0.1f, 0.2f), double(0.1f) / double(0.2f));
    EXPECT_THROW(cs::export_color_from_string("bogus"), crmap::ConfigError);
}

void write_bytes(const std::string& path, const std::string& bytes) {
    std::ofstream(path, std::ios::binary | std::ios::trunc).write(bytes.data(), std::streamsize(bytes.size()));
}

// read_ply(path) must throw FormatError whose message contains `fragment` (the file, line and reason).
void expect_ply_error(const std::string& path, const std::string& fragment) {
    try {
        cs::read_ply(path);
        ADD_FAILURE() << path << " was read";
    } catch (const crmap::FormatError& e) {
        EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
}

TEST(Pcl, ReadPlyAsciiBinaryAndHostileHeaders) {
    const std::string dir = crmap_test::temp_dir("plyread");
    // ascii with double coordinates, an extra property and a face element.
    write_bytes(dir + "/a.ply",
                "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 2\nproperty double x\nproperty double y\n"
                "property double z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                "1.5 -2 3 255\n4 5 6.25 0\n2 0 1\n");
    auto cloud = cs::read_ply(dir + "/a.ply");
    EXPECT_EQ(cloud.xyz, (std::vector<float>{1.5f, -2.0f, 3.0f, 4.0f, 5.0f, 6.25f}));
    // binary little endian, written here byte by byte.
    std::string bin = "ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    const float v[6] = {1, 2, 3, -4, -5, -6};
    bin.append(reinterpret_cast<const char*>(v), sizeof v);
    write_bytes(dir + "/b.ply", bin);
    cloud = cs::read_ply(dir + "/b.ply");
    EXPECT_EQ(cloud.xyz, (std::vector<float>{1, 2, 3, -4, -5, -6}));
    // 2^40 vertices claimed by a 100-byte file: refused before PCL allocates.
    write_bytes(dir + "/h.ply", "ply\nformat binary_little_endian 1.0\nelement vertex 1099511627776\nproperty float x\n"
                                "property float y\nproperty float z\nend_header\n" + std::string(12, '\0'));
    expect_ply_error(dir + "/h.ply", "h.ply:3: element vertex claims 1099511627776");
    // Records without properties take no bytes: PCL looped once per claimed record (a fuzz find).
    write_bytes(dir + "/e.ply", "ply\nformat binary_little_endian 1.0\nelement foo 18446744073709551615\nelement vertex 1\n"
                                "property float x\nproperty float y\nproperty float z\nend_header\n" + std::string(12, '\0'));
    expect_ply_error(dir + "/e.ply", "e.ply:3: element foo claims 18446744073709551615 records but has no properties");
    // truncated binary data, no z, not a PLY, missing file.
    write_bytes(dir + "/t.ply", bin.substr(0, bin.size() - 5));
    EXPECT_THROW(cs::read_ply(dir + "/t.ply"), crmap::FormatError);
    write_bytes(dir + "/z.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n");
    expect_ply_error(dir + "/z.ply", "no 'z' property");
    // ascii values that are not numbers, or overflow, are named where they are (PCL read them as NaN, a
    // point the frontends then skip); "nan", as PCL writes a missing point, is a number.
    const std::string vertices = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    write_bytes(dir + "/w.ply", vertices + "1 2 3\nfive 5 6\n");
    expect_ply_error(dir + "/w.ply", "w.ply:9: 'five' is not a number");
    write_bytes(dir + "/w.ply", vertices + "1e999 2 3\n4 5 6\n");
    expect_ply_error(dir + "/w.ply", "w.ply:8: '1e999' is not a number (or overflows a double)");
    write_bytes(dir + "/w.ply", vertices + "1 2 3\n4 5 6 7\n");
    expect_ply_error(dir + "/w.ply", "w.ply:9: expected 3 vertex values, found 4");
    write_bytes(dir + "/w.ply", vertices + "1e-310 2 3\n4 5 6\n");  // an underflow is a value (0 in float)
    EXPECT_EQ(cs::read_ply(dir + "/w.ply").size(), 2u);
    write_bytes(dir + "/w.ply", vertices + "1 2 3\r\nnan nan nan\r\n");
    cloud = cs::read_ply(dir + "/w.ply");
    ASSERT_EQ(cloud.xyz.size(), 6u);
    EXPECT_EQ(cloud.xyz[2], 3.0f);
    EXPECT_TRUE(std::isnan(cloud.xyz[3]));
    // PCL takes its width and height from obj_info num_cols / num_rows (it aborts on fewer cells than
    // vertices and allocates their product when there are more), and sizes every vertex record by the
    // first vertex's list: both are refused before PCL reads.
    const std::string head = "ply\nformat ascii 1.0\nelement vertex 2\n";
    const std::string body = "property float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 5 6\n";
    for (const char* cells : {"obj_info num_cols 1\nobj_info num_rows 1\n", "obj_info num_cols 100000\nobj_info num_rows 100000\n",
                              "obj_info num_cols 0\n"}) {
        SCOPED_TRACE(cells);
        write_bytes(dir + "/o.ply", std::string("ply\nformat ascii 1.0\n") + cells + "element vertex 2\n" + body);
        expect_ply_error(dir + "/o.ply", "is not the vertex count 2");
    }
    write_bytes(dir + "/o.ply", std::string("ply\nformat ascii 1.0\nobj_info num_cols 2\nobj_info num_rows 1\n") + "element vertex 2\n" + body);
    EXPECT_EQ(cs::read_ply(dir + "/o.ply").xyz, (std::vector<float>{1, 2, 3, 4, 5, 6}));  // as PCL's own writer declares them
    write_bytes(dir + "/l.ply", head + "property float x\nproperty float y\nproperty float z\nproperty list uchar float n\n"
                                       "end_header\n1 2 3 1 0\n4 5 6 1 0\n");
    expect_ply_error(dir + "/l.ply", "l.ply:7: a list property in the vertex element");
    // uchar colours come whole or not at all: PCL aborted on green and blue without red before a float,
    // and on a char red (an ordinary property to PCL) before uchar green and blue (fuzz finds); red
    // alone before x y z made PCL shift them. Colours of other types are ordinary properties.
    const std::string xyz = "property float x\nproperty float y\nproperty float z\n";
    const struct {
        std::string properties, data, refused;  // refused: "" if read
    } colours[] = {
        {xyz + "property uchar green\nproperty uchar blue\nproperty float m\n", "1 2 3 4 5 0.5\n4 5 6 7 8 0.5\n",
         "c.ply:9: vertex colours of type uchar must be red, green, blue"},
        {xyz + "property char red\nproperty uchar green\nproperty uchar blue\nproperty float m\n",
         "1 2 3 4 5 6 0.5\n4 5 6 7 8 9 0.5\n", "c.ply:10: vertex colours of type uchar must be"},
        {"property uchar red\n" + xyz, "4 1 2 3\n7 4 5 6\n", "c.ply:7: vertex colours of type uchar must be"},
        {"property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar red\n" + xyz,
         "4 5 6 4 1 2 3\n7 8 9 7 4 5 6\n", "each once"},
        {"property char red\nproperty float green\n" + xyz, "-4 0.5 1 2 3\n7 0.5 4 5 6\n", ""},
        {xyz + "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty float m\n",
         "1 2 3 4 5 6 0.5\n4 5 6 7 8 9 0.5\n", ""},
    };
    for (const auto& c : colours) {
        SCOPED_TRACE(c.properties);
        write_bytes(dir + "/c.ply", head + c.properties + "end_header\n" + c.data);
        if (c.refused.empty())
            EXPECT_EQ(cs::read_ply(dir + "/c.ply").xyz, (std::vector<float>{1, 2, 3, 4, 5, 6}));
        else
            expect_ply_error(dir + "/c.ply", c.refused);
    }
    // PCL aborted on an obj_info line after blanks (a fuzz find): header lines begin with their keyword.
    write_bytes(dir + "/b.ply", std::string("ply\nformat ascii 1.0\n obj_info is_cyberware_data 0\n") + "element vertex 2\n" + body);
    expect_ply_error(dir + "/b.ply", "b.ply:3: a header line begins with blanks");
    write_bytes(dir + "/n.ply", "VERSION 0.7\n");
    EXPECT_THROW(cs::read_ply(dir + "/n.ply"), crmap::FormatError);
    EXPECT_THROW(cs::read_ply(dir + "/missing.ply"), crmap::IoError);
}

#ifdef CRMAP_CLI_PATH
int run(const std::string& args) { return std::system((std::string(CRMAP_CLI_PATH) + " " + args + " > /dev/null 2>&1").c_str()); }

// `crmap export` writes what the library writes; a bad option writes nothing.
TEST(Pcl, ExportCommand) {
    const Map map = scanned_map();
    const std::string dir = crmap_test::temp_dir("pclcli");
    map.save(dir + "/map.vdb");
    ASSERT_EQ(run("export " + dir + "/map.vdb --ply " + dir + "/m.ply --pcd " + dir + "/m.pcd --color std --voxels known"), 0);
    cs::ExportOptions known;
    known.voxels = cs::ExportVoxels::Known;
    const auto expect = cs::to_pcl_cloud(map, known);
    EXPECT_EQ(cs::read_pcd(dir + "/m.pcd").size(), expect.size());
    EXPECT_EQ(cs::read_ply(dir + "/m.ply").size(), expect.size());
    EXPECT_NE(run("export " + dir + "/map.vdb --ply " + dir + "/x.ply --color hot"), 0);
    EXPECT_FALSE(crmap_test::exists(dir + "/x.ply"));
    EXPECT_NE(run("export " + dir + "/map.vdb"), 0);  // no output named
    EXPECT_NE(run("export " + dir + "/missing.vdb --ply " + dir + "/y.ply"), 0);
    EXPECT_FALSE(crmap_test::exists(dir + "/y.ply"));
    EXPECT_NE(run("export " + dir + "/map.vdb --ply " + dir + "/z.ply --pcd " + dir + "/z.ply"), 0);  // one file for both
    EXPECT_FALSE(crmap_test::exists(dir + "/z.ply"));
    EXPECT_NE(run("export " + dir + "/map.vdb --ply " + dir + "/nodir/z.ply"), 0);  // a folder that does not exist
}
#endif

}  // namespace
