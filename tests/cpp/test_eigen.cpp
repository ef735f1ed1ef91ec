// Eigen at the API boundary (crmap/eigen.h, crmap/sensors/eigen.h) and poses as users have them:
// point matrices of every layout against their coefficients and against packed-row integration bit
// for bit, pose conversions against the transforms they came from, pose composition against the
// product of 4×4 homogeneous matrices, the rotation tolerance against the polar factor known by
// construction, and a 4-decimal quaternion end to end.
#include <gtest/gtest.h>

// GCC 12.0–12.2 with -march=native on an AVX-512 machine reports false -Wmaybe-uninitialized and
// -Warray-bounds inside its own intrinsics headers for Eigen's fixed-size reductions; the diagnostics
// are located in those headers, which Eigen includes first here, so they are silenced there only.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Warray-bounds"
#endif
#include <Eigen/Core>
#include <Eigen/Geometry>
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
#include <cmath>
#include <cstring>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "crmap/eigen.h"
#include "crmap/errors.h"
#include "crmap/integrator.h"
#include "crmap/map.h"
#include "crmap/sensors/camera.h"
#include "crmap/sensors/eigen.h"
#include "crmap/sensors/lidar.h"
#include "crmap/sensors/pose_uncertainty.h"
#include "crmap/sensors/scene.h"
#include "test_support.h"

namespace {

using crmap::Pose;
using crmap::PointSpan;
using crmap::Vec3;

// A function that takes a PointSpan, to show that a matrix converts implicitly.
std::vector<Vec3> points_of(const PointSpan& span) {
    std::vector<Vec3> out;
    for (std::size_t i = 0; i < span.size(); ++i) out.push_back(span[i]);
    return out;
}

template <class M>
void expect_rows(const std::vector<Vec3>& got, const M& m) {
    ASSERT_EQ(got.size(), std::size_t(m.rows()));
    for (Eigen::Index i = 0; i < m.rows(); ++i) {
        EXPECT_EQ(got[std::size_t(i)].x, double(m(i, 0))) << "row " << i;
        EXPECT_EQ(got[std::size_t(i)].y, double(m(i, 1))) << "row " << i;
        EXPECT_EQ(got[std::size_t(i)].z, double(m(i, 2))) << "row " << i;
    }
}

TEST(EigenPoints, EveryLayoutViewsItsCoefficients) {
    // Distinct values everywhere, so a wrong stride reads a wrong number.
    Eigen::MatrixX3d col_major(5, 3);
    for (int i = 0; i < 5; ++i)
        for (int c = 0; c < 3; ++c) col_major(i, c) = 10.0 * i + c + 0.25;
    expect_rows(points_of(col_major), col_major);  // column-major: row stride 1, column stride N

    const Eigen::Matrix<float, Eigen::Dynamic, 3, Eigen::RowMajor> row_major = col_major.cast<float>();
    expect_rows(points_of(row_major), row_major);

    Eigen::Matrix<float, Eigen::Dynamic, 4, Eigen::RowMajor> xyzi(5, 4);  // x y z intensity
    xyzi.leftCols<3>() = row_major;
    xyzi.col(3).setConstant(-7.0f);
    expect_rows(points_of(xyzi), xyzi);
    Eigen::Matrix<double, Eigen::Dynamic, 4> xyzi_col = xyzi.cast<double>();
    expect_rows(points_of(xyzi_col), xyzi_col);

    // Blocks, a dynamic-size matrix with 3 columns, a 3×N cloud as its transpose, a strided map.
    expect_rows(points_of(col_major.middleRows(1, 3)), col_major.middleRows(1, 3));
    const Eigen::MatrixXd dyn = col_major;
    expect_rows(points_of(dyn), dyn);
    const Eigen::Matrix3Xd columns = col_major.transpose();
    expect_rows(points_of(columns.transpose()), col_major);
    const Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>, 0, Eigen::OuterStride<>> strided(
        xyzi_col.data(), 2, 3, Eigen::OuterStride<>(2));  // rows 2 apart in a column-major buffer
    expect_rows(points_of(strided), strided);

    // Through an Eigen::Ref, as a caller's own API may take points (no copy when the layout matches).
    auto through_ref = [](const Eigen::Ref<const Eigen::MatrixX3d>& ref) { return points_of(ref); };
    expect_rows(through_ref(col_major), col_major);
    auto through_row_ref = [](const Eigen::Ref<const Eigen::Matrix<float, Eigen::Dynamic, 3, Eigen::RowMajor>>& ref) {
        return points_of(ref);
    };
    expect_rows(through_row_ref(row_major), row_major);

    // The raw column-stride constructor reads what the matrix does.
    const PointSpan raw(col_major.data(), 5, 1, 5);
    expect_rows(points_of(raw), col_major);

    // A view, not a copy: a change to the matrix shows through it.
    const PointSpan view = crmap::point_span(col_major);
    col_major(2, 1) = -99.0;
    EXPECT_EQ(view[2].y, -99.0);

    // Empty matrices give empty views.
    EXPECT_TRUE(crmap::point_span(Eigen::MatrixX3f(0, 3)).empty());
}

TEST(EigenPoints, OtherColumnCountsAreRejected) {
    const Eigen::MatrixXd five = Eigen::MatrixXd::Zero(4, 5);
    try {
        points_of(five);
        FAIL() << "an N×5 matrix was accepted";
    } catch (const crmap::ConfigError& e) {
        EXPECT_NE(std::string(e.what()).find("4×5"), std::string::npos) << e.what();
    }
    const Eigen::MatrixXf two = Eigen::MatrixXf::Zero(4, 2);
    EXPECT_THROW(points_of(two), crmap::ConfigError);
}

TEST(EigenPoints, IntegrationMatchesPackedRowsBitForBit) {
    // A simulated sweep through integrate_points and integrate_scan: once as packed double rows (the
    // pointer API), once as a column-major Eigen matrix and a float N×4 with intensity.
    const auto sweeps = crmap_test::room_sweeps(2, 90);
    crmap::sensors::LidarModel lidar;
    crmap::IntegratorOptions o;
    o.backend = crmap::Backend::Cpu;
    crmap::Map packed, eigen_map;
    crmap::Integrator ip(packed, o), ie(eigen_map, o);
    for (const auto& s : sweeps) {
        const std::size_t n = s.points.size() / 3;
        crmap::sensors::integrate_points(ip, PointSpan(s.points.data(), n), s.origin, lidar);
        const Eigen::MatrixX3d m = Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>(s.points.data(), Eigen::Index(n), 3);
        crmap::sensors::integrate_points(ie, m, crmap::to_vec3(crmap::to_vector3d(s.origin)), lidar);
    }
    EXPECT_GT(packed.num_voxels(), 0u);
    EXPECT_TRUE(crmap_test::snapshot(packed) == crmap_test::snapshot(eigen_map));

    // integrate_scan in the sensor frame with an Eigen pose: float rows packed vs float N×4.
    const Eigen::Isometry3d T = Eigen::Translation3d(0.3, -0.2, 1.0) * Eigen::AngleAxisd(0.4, Eigen::Vector3d::UnitZ());
    const Pose pose = crmap::to_pose(T, "T_world_sensor");
    const auto& pts = sweeps[0].points;
    std::vector<float> packed_f;
    Eigen::Matrix<float, Eigen::Dynamic, 4, Eigen::RowMajor> xyzi(Eigen::Index(pts.size() / 3), 4);
    for (std::size_t i = 0; i < pts.size() / 3; ++i) {
        for (int c = 0; c < 3; ++c) {
            packed_f.push_back(float(pts[3 * i + std::size_t(c)]));
            xyzi(Eigen::Index(i), c) = packed_f.back();
        }
        xyzi(Eigen::Index(i), 3) = 100.0f;
    }
    crmap::Map a, b;
    crmap::Integrator ia(a, o), ib(b, o);
    crmap::sensors::integrate_scan(ia, PointSpan(packed_f.data(), pts.size() / 3), pose, lidar);
    crmap::sensors::integrate_scan(ib, xyzi, pose, lidar);
    EXPECT_TRUE(crmap_test::snapshot(a) == crmap_test::snapshot(b));
}

TEST(EigenPoses, ConversionsKeepTheTransform) {
    const Eigen::Isometry3d T = Eigen::Translation3d(1.0, -2.0, 0.5) *
                                Eigen::AngleAxisd(0.7, Eigen::Vector3d(1.0, 2.0, -0.5).normalized());
    const Eigen::Vector3d p(0.3, 4.0, -1.2);
    const Eigen::Vector3d want = T * p;
    auto expect_maps = [&](const Pose& pose, double tol, const char* what) {
        const Vec3 got = pose.apply({p.x(), p.y(), p.z()});
        EXPECT_NEAR(got.x, want.x(), tol) << what;
        EXPECT_NEAR(got.y, want.y(), tol) << what;
        EXPECT_NEAR(got.z, want.z(), tol) << what;
        EXPECT_LT(pose.rotation_deviation(), 1e-12) << what;
    };
    // Double inputs agree to rounding; float inputs to float's 6e-8 relative (times |p| ~ 4 m).
    expect_maps(crmap::to_pose(T), 1e-14, "Isometry3d");
    expect_maps(crmap::to_pose(Eigen::Affine3d(T.matrix())), 1e-14, "Affine3d");
    expect_maps(crmap::to_pose(T.matrix()), 1e-14, "Matrix4d");
    expect_maps(crmap::to_pose(Eigen::Matrix<double, 3, 4>(T.matrix().topRows<3>())), 1e-14, "3x4");
    expect_maps(crmap::to_pose(Eigen::AffineCompact3d(T.affine())), 1e-14, "AffineCompact3d");
    expect_maps(crmap::to_pose(Eigen::Isometry3f(T.cast<float>())), 2e-6, "Isometry3f");
    expect_maps(crmap::to_pose(Eigen::MatrixXd(T.matrix())), 1e-14, "MatrixXd");

    // And back: bit for bit for an exact rotation.
    const Pose pose = crmap::to_pose(T);
    EXPECT_TRUE(crmap::to_isometry(pose).matrix() == crmap::to_matrix4(pose));
    const Pose again = crmap::to_pose(crmap::to_isometry(pose));
    EXPECT_EQ(again.R, pose.R);
    EXPECT_EQ(again.t.x, pose.t.x);
    EXPECT_EQ(again.t.z, pose.t.z);
}

TEST(EigenPoses, NonRigidInputIsRejectedNamingTheParameter) {
    Eigen::Affine3d scaled = Eigen::Affine3d::Identity();
    scaled.linear() *= 1.01;  // max |RᵀR − I| = 0.0201
    try {
        crmap::to_pose(scaled, "T_world_lidar");
        FAIL() << "a scaled transform was accepted";
    } catch (const crmap::ConfigError& e) {
        const std::string m = e.what();
        EXPECT_NE(m.find("T_world_lidar"), std::string::npos) << m;
        EXPECT_NE(m.find("max |RᵀR − I| = 0.0201"), std::string::npos) << m;
    }
    Eigen::Matrix4d bad_row = Eigen::Matrix4d::Identity();
    bad_row(3, 0) = 0.5;
    EXPECT_THROW(crmap::to_pose(bad_row), crmap::ConfigError);
    Eigen::Matrix4d mirror = Eigen::Matrix4d::Identity();
    mirror(2, 2) = -1.0;  // orthonormal, det −1
    EXPECT_THROW(crmap::to_pose(mirror), crmap::ConfigError);
    EXPECT_THROW(crmap::to_pose(Eigen::MatrixXd::Identity(3, 3)), crmap::ConfigError);
    Eigen::Matrix4d nan = Eigen::Matrix4d::Identity();
    nan(0, 3) = std::nan("");
    EXPECT_THROW(crmap::to_pose(nan), crmap::ConfigError);
}

// R0 · (I + S) with S symmetric: its polar factor is R0 exactly (I + S is its symmetric positive
// definite part), so the nearest rotation is known by construction; max |MᵀM − I| ≈ 2 max |S|.
Eigen::Matrix3d perturbed(const Eigen::Matrix3d& R0, double s) {
    Eigen::Matrix3d S;
    S << 0.5, 0.2, -0.3, 0.2, -0.4, 0.1, -0.3, 0.1, 0.25;
    return R0 * (Eigen::Matrix3d::Identity() + (s / 0.5) * S);
}

Pose pose_of(const Eigen::Matrix3d& R) {
    Pose p;
    Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(p.R.data()) = R;
    p.t = {0.5, 0.0, 1.0};
    return p;
}

TEST(PoseTolerance, NearRotationsAreOrthonormalisedToTheirPolarFactor) {
    const Eigen::Matrix3d R0 = Eigen::AngleAxisd(1.1, Eigen::Vector3d(0.2, -1.0, 0.4).normalized()).toRotationMatrix();
    const Eigen::Matrix3d M = perturbed(R0, 3e-5);
    const Pose raw = pose_of(M);
    ASSERT_NEAR(raw.rotation_deviation(), 6e-5, 1e-5);  // as a float32 4×4 or a 4-decimal quaternion
    const Pose fixed = raw.orthonormalized("T");
    const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> R(fixed.R.data());
    EXPECT_LT(fixed.rotation_deviation(), 1e-12);
    EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
    EXPECT_LT((R - M).cwiseAbs().maxCoeff(), 1e-4);    // within the input's error of the input
    EXPECT_LT((R - R0).cwiseAbs().maxCoeff(), 1e-14);  // and exactly the polar factor (rounding)
    EXPECT_EQ(fixed.t.x, raw.t.x);

    // from_matrix4 orthonormalises the same way; an exact rotation keeps its bits.
    double m16[16];
    Eigen::Map<Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> m(m16);
    m = crmap::to_matrix4(raw);
    const Pose built = Pose::from_matrix4(m16, "T");
    EXPECT_EQ(built.R, fixed.R);
    const Pose exact = pose_of(R0);
    EXPECT_EQ(exact.orthonormalized("T").R, exact.R);
}

// The pose with rotation R and translation t, filled in directly (no library conversion).
Pose pose_of(const Eigen::Matrix3d& R, const Eigen::Vector3d& t) {
    Pose p = pose_of(R);
    p.t = {t.x(), t.y(), t.z()};
    return p;
}

TEST(PoseCompose, MatchesTheProductOfHomogeneousMatrices) {
    // Entries of R and t are O(1) and |t| ≲ 3 m, so one product of 4×4 matrices rounds each entry
    // by a few ulps of 3: 1e-14 bounds the difference between two summation orders.
    constexpr double kTolerance = 1e-14;
    auto rotation = [](double angle, const Eigen::Vector3d& axis) {
        return Eigen::AngleAxisd(angle, axis.normalized()).toRotationMatrix();
    };
    const std::vector<std::pair<Eigen::Matrix3d, Eigen::Vector3d>> poses = {
        {rotation(0.7, {1.0, 2.0, -0.5}), {1.0, -2.0, 0.5}},
        {rotation(2.9, {-0.3, 0.1, 1.0}), {-0.25, 0.75, 2.0}},
        {rotation(-1.3, {0.0, 1.0, 0.0}), {0.0, 0.0, -1.5}},
        {rotation(3.1, {0.6, -0.8, 0.2}), {2.0, 1.0, 0.125}},
    };
    for (std::size_t i = 0; i < poses.size(); ++i)
        for (std::size_t j = 0; j < poses.size(); ++j) {
            Eigen::Matrix4d A = Eigen::Matrix4d::Identity(), B = Eigen::Matrix4d::Identity();
            A.topLeftCorner<3, 3>() = poses[i].first;
            A.topRightCorner<3, 1>() = poses[i].second;
            B.topLeftCorner<3, 3>() = poses[j].first;
            B.topRightCorner<3, 1>() = poses[j].second;
            const Eigen::Matrix4d want = A * B;
            const Pose T_a_c = pose_of(poses[i].first, poses[i].second).compose(pose_of(poses[j].first, poses[j].second));
            for (int r = 0; r < 3; ++r)
                for (int c = 0; c < 3; ++c)
                    EXPECT_NEAR(T_a_c.R[std::size_t(3 * r + c)], want(r, c), kTolerance) << i << "·" << j << " R" << r << c;
            EXPECT_NEAR(T_a_c.t.x, want(0, 3), kTolerance) << i << "·" << j;
            EXPECT_NEAR(T_a_c.t.y, want(1, 3), kTolerance) << i << "·" << j;
            EXPECT_NEAR(T_a_c.t.z, want(2, 3), kTolerance) << i << "·" << j;
        }
}

TEST(PoseCompose, TheIdentityChangesNothingBitForBit) {
    const Pose T = pose_of(Eigen::AngleAxisd(1.1, Eigen::Vector3d(0.2, -1.0, 0.4).normalized()).toRotationMatrix(),
                           {0.3, -4.0, 1.25});
    for (const Pose& got : {T.compose(Pose{}), Pose{}.compose(T)}) {
        EXPECT_EQ(std::memcmp(got.R.data(), T.R.data(), sizeof(T.R)), 0);
        EXPECT_EQ(std::memcmp(&got.t, &T.t, sizeof(T.t)), 0);
    }
}

TEST(PoseTolerance, BeyondTheToleranceIsRejectedWithTheDeviation) {
    const Eigen::Matrix3d R0 = Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitX()).toRotationMatrix();
    const Pose far = pose_of(perturbed(R0, 1e-3));  // max |RᵀR − I| ≈ 2e-3
    ASSERT_GT(far.rotation_deviation(), Pose::kMaxRotationDeviation);
    for (const auto& build : {std::function<void()>([&] { far.orthonormalized("T_world_camera"); }),
                              std::function<void()>([&] { crmap::to_pose(crmap::to_matrix4(far), "T_world_camera"); })}) {
        try {
            build();
            FAIL() << "a rotation 2e-3 from orthonormal was accepted";
        } catch (const crmap::ConfigError& e) {
            const std::string m = e.what();
            EXPECT_EQ(m.rfind("T_world_camera: rotation is not orthonormal with det +1 (max |RᵀR − I| = 0.002", 0), 0u) << m;
        }
    }
    // A pose used as it is (validate) keeps the tighter bound, and its message says how to pass.
    const Pose near = pose_of(perturbed(R0, 3e-5));
    try {
        near.validate("T_world_sensor");
        FAIL() << "validate accepted an unnormalised rotation";
    } catch (const crmap::ConfigError& e) {
        EXPECT_NE(std::string(e.what()).find("orthonormalized"), std::string::npos) << e.what();
    }
    EXPECT_NO_THROW(near.orthonormalized("T_world_sensor").validate("T_world_sensor"));
}

TEST(PoseTolerance, QuaternionRoundedToFourDecimalsIntegratesEndToEnd) {
    // A camera pose given as a quaternion printed to 4 decimals, turned into a matrix by the usual
    // unit-quaternion formula (Eigen's toRotationMatrix, which assumes |q| = 1): max |RᵀR − I| ~ 1e-4.
    const crmap::sensors::SimulatedDepthCamera cam;
    const Pose exact = crmap::sensors::look_at({-1.5, 0.0, 1.2}, {1.0, 0.2, -0.1});
    const Eigen::Quaterniond q(Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(exact.R.data()).eval());
    auto round4 = [](double v) { return std::round(v * 1e4) / 1e4; };
    const Eigen::Quaterniond printed(round4(q.w()), round4(q.x()), round4(q.y()), round4(q.z()));
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = printed.toRotationMatrix();
    T.translation() = crmap::to_vector3d(exact.t);
    const Pose as_given = pose_of(T.linear());
    ASSERT_GT(as_given.rotation_deviation(), Pose::kMaxUnnormalizedDeviation);
    ASSERT_LT(as_given.rotation_deviation(), Pose::kMaxRotationDeviation);

    const auto scene = crmap::sensors::Scene::box_room_with_pillar();
    const auto depth = cam.render(scene, exact, 5);
    const crmap::sensors::DepthImageView view{depth.data(), cam.width, cam.height, 0};
    const crmap::sensors::PinholeIntrinsics K{cam.fx, cam.fy, cam.cx, cam.cy};
    crmap::sensors::StereoModel stereo;
    stereo.focal_px = cam.fx;
    stereo.baseline_m = cam.baseline_m;
    crmap::Map from_exact, from_printed;
    crmap::Integrator ie(from_exact), ip(from_printed);
    const auto se = crmap::sensors::integrate_depth_image(ie, view, K, exact, stereo);
    const Pose pose = crmap::to_pose(T, "T_world_camera");
    // Within the rounding of the exact rotation (4 decimals: 5e-5 per component, ~2e-4 in R).
    EXPECT_LT((crmap::to_matrix4(pose) - crmap::to_matrix4(exact)).cwiseAbs().maxCoeff(), 3e-4);
    const auto sp = crmap::sensors::integrate_depth_image(ip, view, K, pose, stereo);
    EXPECT_EQ(sp.measurements, se.measurements);
    // The same scene: rays turned by ≤ 3e-4 rad move by ≤ 2.4 mm at the camera's 8 m, so the two maps
    // cover the same voxels but for a few at boundaries (voxel size 0.1 m).
    const auto a = crmap_test::snapshot(from_exact), b = crmap_test::snapshot(from_printed);
    const double n = double(a.index.size());
    EXPECT_GT(n, 1000.0);
    EXPECT_NEAR(double(b.index.size()) / n, 1.0, 0.01);
}

TEST(EigenCovariance, MatricesBecomeCovariancesAndBack) {
    Eigen::Matrix<double, 6, 6> sigma = Eigen::Matrix<double, 6, 6>::Zero();
    sigma.diagonal() << 0.01, 0.02, 0.03, 4e-4, 1e-4, 9e-4;
    sigma(3, 5) = sigma(5, 3) = 3e-4;
    const auto c = crmap::sensors::to_pose_covariance(sigma);
    EXPECT_FALSE(c.planar);
    for (int i = 0; i < 6; ++i)
        for (int j = 0; j < 6; ++j) EXPECT_EQ(c.cov[std::size_t(6 * i + j)], sigma(i, j));
    EXPECT_TRUE(crmap::sensors::to_matrix6(c) == sigma);
    EXPECT_TRUE(crmap::sensors::to_matrix6(crmap::sensors::to_pose_covariance(sigma.cast<float>())) ==
                sigma.cast<float>().cast<double>());

    Eigen::Matrix3d planar;
    planar << 0.04, 0.01, 0.0, 0.01, 0.09, 0.0, 0.0, 0.0, 4e-4;
    const auto p = crmap::sensors::to_planar_pose_covariance(planar);
    EXPECT_TRUE(p.planar);
    EXPECT_EQ(p.cov[1], 0.01);
    EXPECT_EQ(p.cov[35], 4e-4);

    Eigen::Matrix<double, 6, 6> asym = sigma;
    asym(0, 1) = 1e-3;
    EXPECT_THROW(crmap::sensors::to_pose_covariance(asym), crmap::ConfigError);
    Eigen::Matrix<double, 6, 6> indefinite = sigma;
    indefinite(3, 4) = indefinite(4, 3) = 1e-3;  // |corr| > 1 between rx and ry
    EXPECT_THROW(crmap::sensors::to_pose_covariance(indefinite), crmap::ConfigError);
    EXPECT_THROW(crmap::sensors::to_pose_covariance(Eigen::MatrixXd::Identity(5, 5)), crmap::ConfigError);
}

}  // namespace
