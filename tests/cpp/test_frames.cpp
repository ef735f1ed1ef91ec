// One frame shape for every data set (crmap/sensors/frame.h): a data set's frames integrate to the map
// its own frontend call gives, bit for bit; open_dataset names wrong inputs before reading; the PNG
// writer round-trips through the PNG reader.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/datasets.h"
#include "crmap/sensors/filters.h"
#include "crmap/sensors/frame.h"
#include "crmap/sensors/hku.h"
#include "crmap/sensors/image.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace cs = crmap::sensors;

namespace {

std::string data(const std::string& rel) { return crmap_test::data_dir() + "/" + rel; }

#define REQUIRE_DATA(rel) \
    if (!crmap_test::exists(data(rel))) GTEST_SKIP() << "real data not found at " << data(rel)

crmap::MapOptions map_options(double voxel_size_m) {
    crmap::MapOptions o;
    o.voxel_size_m = voxel_size_m;
    return o;
}

// Integrates the data set's first `n` frames through integrate_frame.
crmap_test::MapSnapshot through_frames(const cs::DatasetSpec& spec, std::size_t n, double voxel_size_m) {
    crmap::Map map(map_options(voxel_size_m));
    crmap::Integrator integ(map);
    const cs::FrameSource source = cs::open_dataset(spec);
    for (std::size_t i = 0; i < std::min(n, source.size); ++i) cs::integrate_frame(integ, source.frame(i));
    return crmap_test::snapshot(map);
}

template <class Integrate>
crmap_test::MapSnapshot directly(double voxel_size_m, Integrate integrate) {
    crmap::Map map(map_options(voxel_size_m));
    crmap::Integrator integ(map);
    integrate(integ);
    return crmap_test::snapshot(map);
}

}  // namespace

TEST(Frames, HkuKeyframesAreTheirWorldPointsFromTheLidarOrigin) {
    REQUIRE_DATA("lidar3d_hku1");
    const auto seq = cs::HkuSequence::open(data("lidar3d_hku1"));
    cs::DatasetSpec spec;
    spec.format = "hku";
    spec.inputs = {data("lidar3d_hku1")};
    const auto want = directly(0.2, [&](crmap::Integrator& integ) {
        for (std::size_t i = 0; i < 2; ++i) {
            const auto pts = seq.points_world(i);
            cs::integrate_points(integ, crmap::PointSpan(pts.xyz.data(), pts.size()), seq[i].origin_world, cs::HkuSequence::lidar_model());
        }
    });
    const auto got = through_frames(spec, 2, 0.2);
    EXPECT_GT(got.index.size(), 1000u);
    EXPECT_TRUE(got == want);
    const cs::SensorFrame f = seq.frame(1);
    EXPECT_EQ(f.time_s, seq[1].time_s);
    EXPECT_EQ(f.T_world_sensor.R, seq[1].T_world_body.R);
}

TEST(Frames, CarmenScansAreTheirPlanarPointsThroughTheLogsModel) {
    REQUIRE_DATA("laser2d_carmen");
    const std::string log = data("laser2d_carmen/intel-corrected.log.gz");
    const auto scans = cs::read_carmen(log);
    const cs::LidarModel lidar = cs::CarmenScan::lidar_model();
    const auto want = directly(0.1, [&](crmap::Integrator& integ) {
        for (std::size_t i = 0; i < 5; ++i) {
            const auto pts = scans[i].points_world(cs::CarmenScan::kNoReturnAtM, lidar.max_range_m);
            cs::integrate_points(integ, crmap::PointSpan(pts.data(), pts.size() / 3), scans[i].origin_world(), lidar);
        }
    });
    cs::DatasetSpec spec;
    spec.format = "carmen";
    spec.inputs = {log};
    EXPECT_TRUE(through_frames(spec, 5, 0.1) == want);
    // The frame's pose turns the laser's x axis to its heading.
    const cs::SensorFrame f = scans[3].frame(lidar);
    const crmap::Vec3 ahead = f.T_world_sensor.apply({1.0, 0.0, 0.0});
    EXPECT_NEAR(ahead.x - scans[3].x_m, std::cos(scans[3].theta_rad), 1e-12);
    EXPECT_NEAR(ahead.y - scans[3].y_m, std::sin(scans[3].theta_rad), 1e-12);
}

TEST(Frames, TumFramesAreTheirDepthImagesAtTheMocapPose) {
    REQUIRE_DATA("rgbd_tum_fr2_pioneer");
    const auto seq = cs::TumSequence::open(data("rgbd_tum_fr2_pioneer"));
    cs::DepthImageOptions image;
    image.stride = 4;
    const auto want = directly(0.1, [&](crmap::Integrator& integ) {
        for (std::size_t i = 0; i < 2; ++i) {
            const auto depth = seq.depth_m(i);
            cs::integrate_depth_image(integ, {depth.pixels.data(), depth.width, depth.height, 0}, seq.intrinsics,
                                      seq.frames[i].T_world_camera, cs::TumSequence::depth_model(), image);
        }
    });
    cs::DatasetSpec spec;
    spec.format = "tum";
    spec.inputs = {data("rgbd_tum_fr2_pioneer")};
    spec.image = image;
    EXPECT_TRUE(through_frames(spec, 2, 0.1) == want);
}

TEST(Frames, MiddleburyGivesItsDisparityThroughTheSgbmModel) {
    REQUIRE_DATA("stereo_middlebury/Adirondack");
    const auto scene = cs::MiddleburyScene::open(data("stereo_middlebury/Adirondack"));
    cs::DepthImageOptions image;
    image.stride = 8;
    const auto want = directly(0.05, [&](crmap::Integrator& integ) {
        cs::integrate_disparity_image(integ, scene.disparity_gt, scene.calib, crmap::Pose{}, scene.sgbm_model(4.0), image);
    });
    cs::DatasetSpec spec;
    spec.format = "middlebury";
    spec.inputs = {data("stereo_middlebury/Adirondack")};
    spec.middlebury_sgbm = false;  // the ground truth: no OpenCV needed
    spec.image = image;
    const auto got = through_frames(spec, 1, 0.05);
    EXPECT_GT(got.index.size(), 100u);
    EXPECT_TRUE(got == want);
}

TEST(Frames, TheVeilingFilterJudgesPointsInTheSensorsOwnFrame) {
    // A scan of the analytic room taken at the origin, then placed at a turned and shifted pose: filtering
    // the frame must keep what filtering the sensor-frame points keeps. The world ↔ sensor round trip
    // costs a few ulps of double, far below the 0.25° bins and 0.2 m jumps the filter compares.
    const auto scene = cs::Scene::box_room_with_pillar();
    cs::SimulatedLidar sim;
    sim.rays_azimuth = 360;
    const auto pts_f = sim.scan(scene, {0.0, 0.0, 1.0}, 7);
    std::vector<double> sensor;
    for (std::size_t k = 0; k < pts_f.size(); k += 3) {
        sensor.push_back(pts_f[k]);
        sensor.push_back(pts_f[k + 1]);
        sensor.push_back(pts_f[k + 2] - 1.0);
    }
    crmap::Pose T;
    const double c = std::cos(0.5), s = std::sin(0.5);
    T.R = {c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0};
    T.t = {2.0, -1.0, 1.0};
    std::vector<double> world(sensor.size());
    for (std::size_t k = 0; k < sensor.size(); k += 3) {
        const crmap::Vec3 p = T.apply({sensor[k], sensor[k + 1], sensor[k + 2]});
        world[k] = p.x;
        world[k + 1] = p.y;
        world[k + 2] = p.z;
    }
    cs::SensorFrame f = cs::points_frame(world, T.t, cs::LidarModel{});
    f.T_world_sensor = T;
    cs::FrameFilters filters;
    filters.remove_veiling = true;
    std::size_t removed = 0;
    const auto kept = cs::remove_veiling_points(crmap::PointSpan(sensor.data(), sensor.size() / 3), filters.veiling, &removed);
    crmap::Map a(map_options(0.1)), b(map_options(0.1));
    crmap::Integrator ia(a), ib(b);
    const auto sa = cs::integrate_frame(ia, f, filters);
    const auto sb = cs::integrate_scan(ib, crmap::PointSpan(kept.data(), kept.size() / 3), T, cs::LidarModel{});
    EXPECT_EQ(sa.rays, sb.rays);
    EXPECT_EQ(sa.rays, sensor.size() / 3 - removed);
    ASSERT_EQ(a.num_voxels(), b.num_voxels());
    const auto A = crmap_test::snapshot(a), B = crmap_test::snapshot(b);
    ASSERT_EQ(A.index, B.index);
    double worst = 0.0;
    for (std::size_t i = 0; i < A.mean.size(); ++i) worst = std::max(worst, double(std::fabs(A.mean[i] - B.mean[i])));
    EXPECT_LT(worst, 1e-5);  // the same rays up to the round trip's ulps; float32 means
}

TEST(Frames, AFrameWithoutPointsIntegratesNothing) {
    crmap::Map map(map_options(0.1));
    crmap::Integrator integ(map);
    const auto s = cs::integrate_frame(integ, cs::points_frame({}, {0, 0, 0}, cs::LidarModel{}));
    EXPECT_EQ(s.rays, 0u);
    EXPECT_EQ(map.num_voxels(), 0u);
}

TEST(Frames, WrongInputsAreNamedBeforeAnythingIsRead) {
    const std::string dir = crmap_test::temp_dir("frames_inputs");
    const std::string file = dir + "/points.xyz";
    std::FILE* fp = std::fopen(file.c_str(), "w");
    ASSERT_NE(fp, nullptr);
    std::fputs("1 0 0\n", fp);
    std::fclose(fp);
    auto message = [](const cs::DatasetSpec& spec) {
        try {
            cs::open_dataset(spec);
        } catch (const crmap::ConfigError& e) {
            return std::string(e.what());
        }
        return std::string("no ConfigError");
    };
    cs::DatasetSpec spec;
    spec.format = "xyz";
    spec.inputs = {file, dir};
    EXPECT_EQ(message(spec), dir + ": is a folder; format xyz reads a file");
    spec.format = "hku";
    spec.inputs = {file};
    EXPECT_EQ(message(spec), file + ": is not a folder; format hku reads a folder");
    spec.inputs = {dir, dir};
    EXPECT_EQ(message(spec), "format hku: expected the lidar3d_hku1 folder, got 2 inputs");
    spec.format = "pcd";
    spec.inputs = {};
    EXPECT_EQ(message(spec), "format pcd: expected one or more files, got 0 inputs");
    spec.format = "lidar";
    EXPECT_NE(message(spec).find("unknown data set format 'lidar' (known: hku, pcd, xyz, ply, graph, carmen, tum, middlebury)"),
              std::string::npos);
    // A file of points, seen from its origin, is one frame.
    spec.format = "xyz";
    spec.inputs = {file};
    spec.cloud_origin_world = {0.0, 0.0, 0.5};
    const cs::FrameSource source = cs::open_dataset(spec);
    ASSERT_EQ(source.size, 1u);
    const cs::SensorFrame f = source.frame(0);
    EXPECT_EQ(f.source, file);
    EXPECT_EQ(f.points_world, (std::vector<double>{1.0, 0.0, 0.0}));
    EXPECT_EQ(f.T_world_sensor.t.z, 0.5);
    // A frame past the end is named, not read out of bounds.
    try {
        source.frame(1);
        ADD_FAILURE() << "frame 1 of 1 was read";
    } catch (const crmap::ConfigError& e) {
        EXPECT_EQ(std::string(e.what()), "xyz " + file + ": frame 1 asked for, the data set has 1 frame");
    }
}

// A frame whose parts disagree is refused before anything is integrated: an image whose pixels are
// not width × height, points that are not triples, a bad model even without points.
TEST(Frames, InconsistentFramesAreRefusedAndChangeNothing) {
    crmap::Map map(map_options(0.1));
    crmap::Integrator integ(map);
    cs::SensorFrame depth;
    depth.kind = cs::FrameKind::DepthImage;
    depth.image.width = 640;
    depth.image.height = 480;
    depth.image.pixels.assign(10, 2.0f);
    EXPECT_THROW(cs::integrate_frame(integ, depth), crmap::ConfigError);
    cs::SensorFrame points = cs::points_frame({1.0, 0.0, 0.0, 2.0}, {0, 0, 0}, cs::LidarModel{});
    EXPECT_THROW(cs::integrate_frame(integ, points), crmap::ConfigError);
    cs::LidarModel bad;
    bad.sigma_m = -1.0;
    EXPECT_THROW(cs::integrate_frame(integ, cs::points_frame({}, {0, 0, 0}, bad)), crmap::ConfigError);
    EXPECT_EQ(map.num_voxels(), 0u);
}

TEST(Png, WrittenPicturesReadBackPixelForPixel) {
    const std::string dir = crmap_test::temp_dir("png_write");
    cs::RgbImage img(7, 3);
    for (int y = 0; y < img.height; ++y)
        for (int x = 0; x < img.width; ++x) img.set(x, y, std::uint8_t(30 * x), std::uint8_t(80 * y), std::uint8_t(x * y));
    const std::string path = dir + "/pic.png";
    cs::write_png(path, img);
    const cs::PngImage back = cs::read_png(path);
    ASSERT_EQ(back.width, 7);
    ASSERT_EQ(back.height, 3);
    ASSERT_EQ(back.channels, 3);
    ASSERT_EQ(back.bit_depth, 8);
    for (int y = 0; y < img.height; ++y)
        for (int x = 0; x < img.width; ++x)
            for (int c = 0; c < 3; ++c) EXPECT_EQ(back.at(x, y, c), img.rgb[(std::size_t(y) * 7 + std::size_t(x)) * 3 + std::size_t(c)]);
    // A picture whose buffer disagrees with its size is refused, and the old file stays.
    cs::RgbImage bad(4, 4);
    bad.rgb.pop_back();
    EXPECT_THROW(cs::write_png(path, bad), crmap::ConfigError);
    EXPECT_EQ(cs::read_png(path).width, 7);
    EXPECT_THROW(cs::write_png(dir + "/no/such/folder/pic.png", img), crmap::IoError);
}
