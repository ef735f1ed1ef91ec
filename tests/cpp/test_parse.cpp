// The parsers from memory (crmap/sensors/parse.h): for a real file's bytes they give what the file
// readers give, and they reject malformed input with the caller's name and the line or byte offset
// where it breaks (worked out here by hand from the input).
#include <gtest/gtest.h>

#include <cstdint>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "crmap/errors.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/parse.h"
#include "test_support.h"

namespace {

namespace cs = crmap::sensors;

std::string file_bytes(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    std::ostringstream bytes;
    bytes << in.rdbuf();
    return bytes.str();
}

// The message of the FormatError that `parse` throws; "" when it throws none.
template <class Parse>
std::string format_error(Parse&& parse) {
    try {
        parse();
    } catch (const crmap::FormatError& e) {
        return e.what();
    }
    return "";
}

bool same_pose(const crmap::Pose& a, const crmap::Pose& b) {
    return a.R == b.R && a.t.x == b.t.x && a.t.y == b.t.y && a.t.z == b.t.z;
}

TEST(Parse, GivesWhatTheReadersGiveForTheSameBytes) {
    const std::string dir = crmap_test::data_dir();
    const std::string pcd = dir + "/lidar3d_hku1/Scans/000000.pcd", poses = dir + "/lidar3d_hku1/optimized_poses.txt";
    const std::string png = dir + "/stereo_middlebury/Adirondack/mask0nocc.png", pfm = dir + "/stereo_middlebury/Piano/disp0GT.pfm";
    const std::string calib = dir + "/stereo_middlebury/Adirondack/calib.txt", graph = dir + "/octomap_fixtures/spherical_scan.graph";
    for (const std::string& p : {pcd, poses, png, pfm, calib, graph})
        if (!crmap_test::exists(p)) GTEST_SKIP() << "real data not found at " << p;

    const auto cloud = cs::parse_pcd(file_bytes(pcd), pcd);
    EXPECT_GT(cloud.size(), 0u);
    EXPECT_EQ(cloud.xyz, cs::read_pcd(pcd).xyz);

    const auto parsed_poses = cs::parse_kitti_poses(file_bytes(poses), poses), read_poses = cs::read_kitti_poses(poses);
    ASSERT_EQ(parsed_poses.size(), read_poses.size());
    for (std::size_t i = 0; i < read_poses.size(); ++i) EXPECT_TRUE(same_pose(parsed_poses[i], read_poses[i])) << "pose " << i;

    const auto mask = cs::parse_png(file_bytes(png), png), mask_read = cs::read_png(png);
    EXPECT_EQ(mask.width, mask_read.width);
    EXPECT_EQ(mask.height, mask_read.height);
    EXPECT_EQ(mask.channels, mask_read.channels);
    EXPECT_EQ(mask.samples, mask_read.samples);

    // Pixel bits, since the ground truth holds inf for unknown disparities.
    const auto disp = cs::parse_pfm(file_bytes(pfm), pfm), disp_read = cs::read_pfm(pfm);
    ASSERT_EQ(disp.pixels.size(), disp_read.pixels.size());
    EXPECT_EQ(std::memcmp(disp.pixels.data(), disp_read.pixels.data(), disp.pixels.size() * sizeof(float)), 0);

    const auto c = cs::parse_middlebury_calib(file_bytes(calib), calib), c_read = crmap::sensors::StereoCalibration::read_middlebury(calib);
    EXPECT_EQ(c.focal_px, c_read.focal_px);
    EXPECT_EQ(c.baseline_m, c_read.baseline_m);
    EXPECT_EQ(c.doffs_px, c_read.doffs_px);
    EXPECT_EQ(c.width, c_read.width);

    const auto nodes = cs::parse_scan_graph(file_bytes(graph), graph), nodes_read = cs::read_scan_graph(graph);
    ASSERT_EQ(nodes.size(), nodes_read.size());
    for (std::size_t i = 0; i < nodes.size(); ++i) {
        EXPECT_EQ(nodes[i].points_sensor.xyz, nodes_read[i].points_sensor.xyz);
        EXPECT_TRUE(same_pose(nodes[i].T_world_sensor, nodes_read[i].T_world_sensor));
    }
}

TEST(Parse, ErrorsNameTheSourceAndWhereItBreaks) {
    // Text formats: the name and the line.
    EXPECT_EQ(format_error([] { cs::parse_xyz("1 2 3\n# a comment\n4 5\n", "robot 3/scan"); }).rfind("robot 3/scan:3: ", 0), 0u);
    EXPECT_EQ(format_error([] { cs::parse_kitti_poses("1 0 0 0 0 1 0 0 0 0 1 0\n\n1 2 3\n", "poses from the net"); })
                  .rfind("poses from the net:3: ", 0),
              0u);
    EXPECT_EQ(format_error([] { cs::parse_carmen("PARAM x\nFLASER 3 1 2 3 0 0 0 0 0 0\n", "log"); }).rfind("log:2: ", 0), 0u);
    // A file without a FLASER line (another file, or other laser messages) is no log this reader can
    // use: an error naming it and what it starts with, not an empty list of scans.
    const std::string robotlaser = format_error([] { cs::parse_carmen("# c\nODOM 0 0 0\nROBOTLASER1 0 -1.5\n", "new.log"); });
    EXPECT_EQ(robotlaser.rfind("new.log: no FLASER line in 2 lines (the first starts with 'ODOM')", 0), 0u) << robotlaser;
    EXPECT_EQ(format_error([] { cs::parse_carmen("", "empty.log"); }).rfind("empty.log: no FLASER line in 0 lines:", 0), 0u);
    EXPECT_EQ(format_error([] { cs::parse_tum_association("a.png b.png 1 2 3\n", "assoc", "/nonexistent"); }).rfind("assoc:1: ", 0), 0u);
    // Binary formats: the name and the byte offset. "Pf\n2 2\n-1\n" is 10 bytes; the 2 × 2 floats that
    // follow need 16 and only 8 are there.
    const std::string pfm = std::string("Pf\n2 2\n-1\n") + std::string(8, '\0');
    EXPECT_EQ(format_error([&] { cs::parse_pfm(pfm, "pfm"); }).rfind("pfm: byte 10: ", 0), 0u);
    EXPECT_EQ(format_error([] { cs::parse_png("not a png at all", "image 7"); }).rfind("image 7: byte 0: ", 0), 0u);
    const std::uint32_t nodes = 1000;  // a node count the 4 bytes of the input cannot hold
    std::string graph(4, '\0');
    std::memcpy(&graph[0], &nodes, 4);
    EXPECT_EQ(format_error([&] { cs::parse_scan_graph(graph, "graph"); }).rfind("graph: byte 0: ", 0), 0u);
    EXPECT_EQ(format_error([] { cs::parse_pcd("VERSION .7\nFIELDS x y z\n", "pcd"); }).rfind("pcd:3: ", 0), 0u);
    // Whatever the reader, a file's own bytes are quoted as \xNN, never printed raw.
    const std::string binary_width = std::string("Pf\n\xff\x01 2\n-1\n") + std::string(16, '\0');
    EXPECT_NE(format_error([&] { cs::parse_pfm(binary_width, "pfm"); }).find("invalid width '\\xff\\x01'"), std::string::npos);
    EXPECT_NE(format_error([] { cs::parse_kitti_poses("1 0 0 0 0 1 0 0 0 0 1 \x80\x7f\n", "poses"); }).find("'\\x80\\x7f' is not a number"),
              std::string::npos);
}

}  // namespace
