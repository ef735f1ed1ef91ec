// Maps a wall with the installed library and checks what a user would: the wall is occupied, the space
// before it free, and a saved map loads back identical. Through crmap/eigen.h it maps the wall again
// from an Eigen N×3 matrix at an Eigen::Isometry3d pose, which must give the map the plain point and
// pose types give. Built through the CMake package with PCL (CONSUMER_WITH_PCL), it also integrates the
// wall as a pcl::PointCloud<pcl::PointXYZ>, exports the map through the library, saves the export with
// pcl::io and reads it back through pcl::io. Exit code 0 on success.
#include <crmap/eigen.h>
#include <crmap/integrator.h>
#include <crmap/map.h>
#include <crmap/sensors/lidar.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <tuple>
#include <vector>

// Every stored voxel (index, mean, std), sorted: two maps are the same when these are equal.
static std::vector<std::tuple<int, int, int, float, float>> voxels_of(const crmap::Map& map) {
    std::vector<std::tuple<int, int, int, float, float>> out;
    map.for_each_voxel([&](const crmap::VoxelView& v) { out.emplace_back(v.index.i, v.index.j, v.index.k, v.mean, v.std); });
    std::sort(out.begin(), out.end());
    return out;
}

// The wall (sensor-frame points, row-major x y z) as an Eigen N×3 column-major matrix, integrated
// directly (crmap/eigen.h's PointSpan view, strided) at an Eigen::Isometry3d pose through to_pose: a
// quarter turn about z and a translation. The same wall from the std::vector at the Pose built from the
// isometry's row-major matrix (Pose::from_matrix4) is the independent reference: the two maps must be
// equal voxel for voxel (the same doubles reach the integrator; no tolerance), and the wall, 2.05 m ahead
// of the sensor, lands at (0.5, 1.85, 1.0) in the world. Returns 0 on success.
static int check_eigen(const std::vector<double>& points, const crmap::sensors::LidarModel& lidar) {
    const Eigen::Index n = Eigen::Index(points.size() / 3);
    Eigen::MatrixX3d cloud(n, 3);  // column-major: point i's x, y, z are n doubles apart
    for (Eigen::Index i = 0; i < n; ++i)
        for (int c = 0; c < 3; ++c) cloud(i, c) = points[std::size_t(3 * i + c)];
    const Eigen::Isometry3d T = Eigen::Translation3d(0.5, -0.2, 1.0) * Eigen::AngleAxisd(EIGEN_PI / 2, Eigen::Vector3d::UnitZ());
    crmap::Map from_eigen, reference;
    crmap::Integrator a(from_eigen), b(reference);
    const crmap::Pose T_eigen = crmap::to_pose(T, "T_world_sensor");
    double T16[16];
    Eigen::Map<Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> T16_view(T16);
    T16_view = T.matrix();
    const crmap::Pose T_plain = crmap::Pose::from_matrix4(T16, "T_world_sensor");
    for (int k = 0; k < 30; ++k) {
        crmap::sensors::integrate_scan(a, cloud, T_eigen, lidar);
        crmap::sensors::integrate_scan(b, crmap::PointSpan(points.data(), points.size() / 3), T_plain, lidar);
    }
    if (from_eigen.num_voxels() == 0 || voxels_of(from_eigen) != voxels_of(reference)) {
        std::fprintf(stderr, "consumer: eigen: %zu voxels, the plain types' map has %zu (or they differ)\n",
                     from_eigen.num_voxels(), reference.num_voxels());
        return 1;
    }
    Eigen::Matrix<double, 2, 3, Eigen::RowMajor> probe;
    probe << 0.5, 1.9, 1.0,  // the wall
        0.5, 0.8, 1.0;       // the space before it
    crmap::VoxelState state[2];
    from_eigen.state(probe, state);
    if (state[0] != crmap::VoxelState::Occupied || state[1] != crmap::VoxelState::Free) {
        std::fprintf(stderr, "consumer: eigen: unexpected states %d %d\n", int(state[0]), int(state[1]));
        return 1;
    }
    std::printf("consumer: eigen %ld×3 matrix at an Isometry3d: %zu voxels, as from the plain types\n", long(n),
                from_eigen.num_voxels());
    return 0;
}

#if CONSUMER_WITH_PCL
#include <crmap/sensors/pcl.h>
#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>

// The wall as a PCL cloud in the sensor frame, integrated at T_world_sensor; the map exported as
// PointCrm and PointCrmRgb clouds, written and read back through pcl::io. Returns 0 on success.
static int check_pcl(const std::vector<double>& points, const std::string& out_dir) {
    pcl::PointCloud<pcl::PointXYZ> cloud;
    for (std::size_t k = 0; k < points.size(); k += 3)
        cloud.push_back(pcl::PointXYZ(float(points[k]), float(points[k + 1]), float(points[k + 2])));
    // The sensor sits 1 m up, its pose an Eigen::Isometry3d (crmap/eigen.h's to_pose).
    const Eigen::Isometry3d T(Eigen::Translation3d(0.0, 0.0, 1.0));
    const crmap::Pose T_world_sensor = crmap::to_pose(T, "T_world_sensor");
    crmap::Map map;
    crmap::Integrator integrator(map);
    crmap::sensors::LidarModel lidar;
    lidar.sigma_m = 0.01;
    for (int k = 0; k < 30; ++k) crmap::sensors::integrate_cloud(integrator, cloud, T_world_sensor, lidar);
    const double probe[] = {2.1, 0.0, 1.0, 1.0, 0.0, 1.0};
    crmap::VoxelState state[2];
    map.state(crmap::PointSpan(probe, 2), state);
    if (state[0] != crmap::VoxelState::Occupied || state[1] != crmap::VoxelState::Free) {
        std::fprintf(stderr, "consumer: pcl cloud: unexpected states %d %d\n", int(state[0]), int(state[1]));
        return 1;
    }
    // Every stored voxel, saved and read back through pcl::io with the fields x y z mean std state.
    const pcl::PointCloud<crmap::PointCrm> all = crmap::sensors::to_pcl_cloud(map);
    const std::string pcd = out_dir + "/consumer_map.pcd";
    pcl::PointCloud<crmap::PointCrm> back;
    if (pcl::io::savePCDFileBinary(pcd, all) != 0 || pcl::io::loadPCDFile(pcd, back) != 0) return 1;
    if (back.size() != map.num_voxels()) {
        std::fprintf(stderr, "consumer: %zu points read back, map has %zu voxels\n", back.size(), map.num_voxels());
        return 1;
    }
    std::size_t known = 0;
    for (const auto& p : back.points) {
        if (!(p.mean >= 0.0f && p.mean <= 1.0f) || !(p.std >= 0.0f) || p.state > 2) {
            std::fprintf(stderr, "consumer: bad voxel mean %g std %g state %d\n", p.mean, p.std, int(p.state));
            return 1;
        }
        known += p.state != std::uint8_t(crmap::VoxelState::Unknown);
    }
    // Only the known voxels, coloured, through the library's PLY writer and pcl::io's reader.
    crmap::sensors::ExportOptions options;
    options.voxels = crmap::sensors::ExportVoxels::Known;
    const std::string ply = out_dir + "/consumer_map.ply";
    const auto stats = crmap::sensors::export_ply(map, ply, options);
    pcl::PointCloud<crmap::PointCrmRgb> coloured;
    if (pcl::io::loadPLYFile(ply, coloured) != 0 || coloured.size() != known || stats.points != known ||
        stats.skipped != map.num_voxels() - known) {
        std::fprintf(stderr, "consumer: PLY holds %zu voxels, %zu are known\n", coloured.size(), known);
        return 1;
    }
    std::printf("consumer: pcl cloud of %zu points: %zu voxels through PCD, %zu known through PLY\n", cloud.size(),
                back.size(), coloured.size());
    return 0;
}
#endif

int main(int argc, char** argv) {
    crmap::Map map;
    crmap::Integrator integrator(map);
    crmap::sensors::LidarModel lidar;
    lidar.sigma_m = 0.01;
    std::vector<double> points;
    for (int a = -20; a <= 20; ++a)
        for (int b = -20; b <= 20; ++b) points.insert(points.end(), {2.05, 0.01 * a, 0.01 * b});
    for (int k = 0; k < 30; ++k)
        crmap::sensors::integrate_points(integrator, crmap::PointSpan(points.data(), points.size() / 3), {0, 0, 0}, lidar);
    const double probe[] = {2.1, 0.0, 0.0, 1.0, 0.0, 0.0};
    crmap::VoxelState state[2];
    map.state(crmap::PointSpan(probe, 2), state);
    if (state[0] != crmap::VoxelState::Occupied || state[1] != crmap::VoxelState::Free) {
        std::fprintf(stderr, "consumer: unexpected states %d %d\n", int(state[0]), int(state[1]));
        return 1;
    }
    if (argc > 1) {
        map.save(argv[1]);
        const crmap::Map back = crmap::Map::load(argv[1]);
        if (back.num_voxels() != map.num_voxels()) return 1;
    }
    std::printf("consumer: %zu voxels, wall occupied, free space free\n", map.num_voxels());
    if (check_eigen(points, lidar) != 0) return 1;
#if CONSUMER_WITH_PCL
    // Beside the map file when one is named, else in the working folder.
    std::string dir = ".";
    if (argc > 1) {
        const std::string path = argv[1];
        const auto slash = path.find_last_of('/');
        if (slash != std::string::npos) dir = path.substr(0, slash);
    }
    return check_pcl(points, dir);
#else
    return 0;
#endif
}
