#include "crmap/sensors/datasets.h"

#include <bzlib.h>
#include <sys/stat.h>
#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

#include "crmap/errors.h"
#include "crmap/sensors/parse.h"
#include "text_parse.h"

namespace crmap {
namespace sensors {

namespace {

bool ends_with(const std::string& s, const std::string& suffix) {
    return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

bool is_file(const std::string& p) {
    struct stat st;
    return ::stat(p.c_str(), &st) == 0 && S_ISREG(st.st_mode);
}

[[noreturn]] void inflate_cap_exceeded(const std::string& path, const char* kind, std::size_t packed, const InflateLimits& limits) {
    throw CapacityError(path + ": " + std::to_string(packed) + " bytes of " + kind + " data inflate to more than the " +
                        std::to_string(limits.allowance(packed)) + " bytes allowed (InflateLimits: " + std::to_string(limits.max_ratio) +
                        "x the compressed size, at least " + std::to_string(limits.min_allowance_bytes) + ", at most " +
                        std::to_string(limits.max_bytes) + "); refused");
}

// gzip (one or more members, as gzip and zcat accept), inflated in memory up to the allowance.
std::string inflate_gzip(const std::string& packed, const std::string& path, const InflateLimits& limits) {
    const std::uint64_t allowed = limits.allowance(packed.size());
    z_stream z;
    std::memset(&z, 0, sizeof z);
    if (inflateInit2(&z, 15 + 16) != Z_OK) throw FormatError(path + ": cannot start gzip decompression");
    struct End {
        z_stream* z;
        ~End() { inflateEnd(z); }
    } end{&z};
    std::string out;
    std::vector<char> buf(1 << 16);
    std::size_t in_pos = 0;
    for (;;) {
        // zlib counts in 32 bits: feed the input in pieces.
        const std::size_t chunk = std::min<std::size_t>(packed.size() - in_pos, 1u << 30);
        z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(packed.data() + in_pos));
        z.avail_in = uInt(chunk);
        z.next_out = reinterpret_cast<Bytef*>(buf.data());
        z.avail_out = uInt(buf.size());
        const int rc = inflate(&z, Z_NO_FLUSH);
        const std::size_t consumed = chunk - z.avail_in;
        in_pos += consumed;
        const std::size_t got = buf.size() - z.avail_out;
        if (out.size() + got > allowed) inflate_cap_exceeded(path, "gzip", packed.size(), limits);
        out.append(buf.data(), got);
        if (rc == Z_STREAM_END) {
            if (in_pos == packed.size()) return out;
            if (inflateReset(&z) != Z_OK) throw FormatError(path + ": cannot restart gzip decompression");
            continue;  // the next member
        }
        if (rc != Z_OK && rc != Z_BUF_ERROR)
            throw FormatError(path + ": byte " + std::to_string(in_pos) + ": gzip stream is corrupt after " + std::to_string(out.size()) +
                              " inflated bytes: " + (z.msg ? z.msg : "zlib error " + std::to_string(rc)));
        if (got == 0 && consumed == 0)  // no progress: the input ended inside the stream
            throw FormatError(path + ": gzip stream is truncated after " + std::to_string(out.size()) + " inflated bytes");
    }
}

// bzip2 (one or more streams, as bzip2 and bzcat accept), inflated in memory up to the allowance.
std::string inflate_bzip2(const std::string& packed, const std::string& path, const InflateLimits& limits) {
    const std::uint64_t allowed = limits.allowance(packed.size());
    std::string out;
    std::vector<char> buf(1 << 16);
    std::size_t in_pos = 0;
    do {
        bz_stream s;
        std::memset(&s, 0, sizeof s);
        if (BZ2_bzDecompressInit(&s, 0, 0) != BZ_OK) throw FormatError(path + ": cannot start bzip2 decompression");
        struct End {
            bz_stream* s;
            ~End() { BZ2_bzDecompressEnd(s); }
        } end{&s};
        int rc;
        do {
            const std::size_t chunk = std::min<std::size_t>(packed.size() - in_pos, 1u << 30);
            s.next_in = const_cast<char*>(packed.data() + in_pos);
            s.avail_in = unsigned(chunk);
            s.next_out = buf.data();
            s.avail_out = unsigned(buf.size());
            rc = BZ2_bzDecompress(&s);
            in_pos += chunk - s.avail_in;
            const std::size_t got = buf.size() - s.avail_out;
            if (out.size() + got > allowed) inflate_cap_exceeded(path, "bzip2", packed.size(), limits);
            out.append(buf.data(), got);
            if (rc == BZ_OK && got == 0 && in_pos == packed.size()) break;  // input ended inside the stream
        } while (rc == BZ_OK);
        if (rc == BZ_OK)
            throw FormatError(path + ": bzip2 stream is truncated after " + std::to_string(out.size()) + " inflated bytes");
        if (rc != BZ_STREAM_END)
            throw FormatError(path + ": byte " + std::to_string(in_pos) + ": bzip2 stream is corrupt after " + std::to_string(out.size()) +
                              " inflated bytes (bzip2 status " + std::to_string(rc) + ")");
    } while (in_pos < packed.size());
    return out;
}

// The whole file, decompressed when it ends in .gz or .bz2.
std::string read_maybe_compressed(const std::string& path, const InflateLimits& limits) {
    if (ends_with(path, ".gz")) return inflate_gzip(detail::read_whole_file(path), path, limits);
    if (ends_with(path, ".bz2")) return inflate_bzip2(detail::read_whole_file(path), path, limits);
    return detail::read_whole_file(path);
}

// Calls fn(tokens, line_no) for every non-empty, non-comment line.
template <class Fn>
void for_each_line(const std::string& text, Fn&& fn) {
    std::size_t pos = 0, line_no = 0;
    while (pos < text.size()) {
        const std::size_t eol = text.find('\n', pos);
        const std::string line = text.substr(pos, (eol == std::string::npos ? text.size() : eol) - pos);
        pos = eol == std::string::npos ? text.size() : eol + 1;
        ++line_no;
        const auto tok = detail::split_ws(line);
        if (tok.empty() || tok[0][0] == '#') continue;
        fn(tok, line_no);
    }
}

double number(const std::vector<std::string>& tok, std::size_t i, const std::string& where, const char* what) {
    double v;
    if (i >= tok.size() || !detail::parse_double(tok[i], &v)) throw FormatError(where + ": expected " + what);
    return v;
}

// Little-endian binary cursor with bounds checks that name the byte offset.
struct Cursor {
    const std::string& b;
    const std::string& path;
    std::size_t pos = 0;
    template <class T>
    T get(const char* what) {
        if (pos + sizeof(T) > b.size())
            throw FormatError(path + ": byte " + std::to_string(pos) + ": truncated, expected " + what);
        T v;
        std::memcpy(&v, b.data() + pos, sizeof(T));
        pos += sizeof(T);
        return v;
    }
    void expect_count(std::int32_t want, const char* what) {
        const std::size_t at = pos;
        const auto n = get<std::int32_t>(what);
        if (n != want)
            throw FormatError(path + ": byte " + std::to_string(at) + ": expected " + std::to_string(want) + " for " + what +
                              ", found " + std::to_string(n));
    }
};

}  // namespace

Pose pose_from_quaternion(const Vec3& t, double w, double x, double y, double z) {
    const double n = std::sqrt(w * w + x * x + y * y + z * z);
    if (!(std::isfinite(n) && n > 1e-12)) throw ConfigError("quaternion is zero or not finite");
    w /= n, x /= n, y /= n, z /= n;
    Pose p;
    p.R = {1 - 2 * (y * y + z * z), 2 * (x * y - z * w),     2 * (x * z + y * w),
           2 * (x * y + z * w),     1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
           2 * (x * z - y * w),     2 * (y * z + x * w),     1 - 2 * (x * x + y * y)};
    p.t = t;
    p.validate("pose");
    return p;
}

PointCloudXYZ parse_xyz(const std::string& text, const std::string& name) {
    PointCloudXYZ cloud;
    for_each_line(text, [&](const std::vector<std::string>& tok, std::size_t line_no) {
        const std::string where = name + ":" + std::to_string(line_no);
        if (tok.size() != 3) throw FormatError(where + ": expected 'x y z', found " + std::to_string(tok.size()) + " fields");
        for (std::size_t i = 0; i < 3; ++i) cloud.xyz.push_back(float(number(tok, i, where, "a number")));
    });
    return cloud;
}

std::vector<ScanNode> parse_scan_graph(const std::string& b, const std::string& name) {
    Cursor c{b, name};
    const auto n_nodes = c.get<std::uint32_t>("the node count");
    // A node takes at least 72 bytes: its point count, translation (size + 3 doubles), quaternion
    // (size + 4 doubles) and id; the nodes are allocated only for what the file can hold.
    if (std::uint64_t(n_nodes) * 72 > b.size() - c.pos)
        throw FormatError(name + ": byte 0: node count " + std::to_string(n_nodes) + " needs at least " +
                          std::to_string(std::uint64_t(n_nodes) * 72) + " bytes, the file has " + std::to_string(b.size() - c.pos) + " after it");
    std::vector<ScanNode> nodes(n_nodes);
    for (ScanNode& node : nodes) {
        const auto n_pts = c.get<std::uint32_t>("a point count");
        if (std::uint64_t(n_pts) * 28 > b.size() - c.pos)
            throw FormatError(name + ": byte " + std::to_string(c.pos) + ": point count " + std::to_string(n_pts) + " exceeds the file");
        node.points_sensor.xyz.reserve(std::size_t(n_pts) * 3);
        for (std::uint32_t k = 0; k < n_pts; ++k) {
            c.expect_count(3, "a point's size");
            for (int a = 0; a < 3; ++a) node.points_sensor.xyz.push_back(float(c.get<double>("a point coordinate")));
        }
        c.expect_count(3, "the translation's size");
        Vec3 t;
        t.x = c.get<double>("the translation");
        t.y = c.get<double>("the translation");
        t.z = c.get<double>("the translation");
        const std::size_t q_at = c.pos;
        c.expect_count(4, "the quaternion's size");
        const double qw = c.get<double>("the quaternion"), qx = c.get<double>("the quaternion"),
                     qy = c.get<double>("the quaternion"), qz = c.get<double>("the quaternion");
        try {
            node.T_world_sensor = pose_from_quaternion(t, qw, qx, qy, qz);
        } catch (const ConfigError& e) {
            throw FormatError(name + ": byte " + std::to_string(q_at) + ": " + e.what());
        }
        node.id = c.get<std::uint32_t>("the node id");
    }
    const auto n_edges = c.get<std::uint32_t>("the edge count");
    for (std::uint32_t e = 0; e < n_edges; ++e) {
        c.get<std::uint32_t>("an edge's first node");
        c.get<std::uint32_t>("an edge's second node");
        c.expect_count(3, "an edge translation's size");
        for (int k = 0; k < 3; ++k) c.get<double>("an edge translation");
        c.expect_count(4, "an edge quaternion's size");
        for (int k = 0; k < 4; ++k) c.get<double>("an edge quaternion");
    }
    return nodes;
}

std::vector<double> CarmenScan::points_world(double no_return_at_m, double max_range_m) const {
    return planar_scan_points_world(x_m, y_m, theta_rad, -1.5707963267948966, angle_step_rad, ranges_m, no_return_at_m,
                                    max_range_m);
}

std::vector<CarmenScan> parse_carmen(const std::string& text, const std::string& name) {
    std::vector<CarmenScan> scans;
    std::size_t lines = 0;
    std::string first_message;  // the first line's first token, for the error of a log without FLASER lines
    for_each_line(text, [&](const std::vector<std::string>& tok, std::size_t line_no) {
        if (lines++ == 0) first_message = tok[0];
        if (tok[0] != "FLASER") return;
        const std::string where = name + ":" + std::to_string(line_no);
        const double n = number(tok, 1, where, "the beam count");
        if (!(n >= 1 && n <= 100000 && n == std::floor(n))) throw FormatError(where + ": invalid beam count '" + detail::quoted_text(tok[1]) + "'");
        const std::size_t beams = std::size_t(n);
        if (tok.size() < 2 + beams + 6) throw FormatError(where + ": expected " + std::to_string(beams) + " ranges and two poses");
        CarmenScan s;
        if (beams == 180 || beams == 181)
            s.angle_step_rad = 3.141592653589793 / 180.0;
        else if (beams == 360 || beams == 361)
            s.angle_step_rad = 3.141592653589793 / 360.0;
        else
            throw FormatError(where + ": " + std::to_string(beams) + " beams: the beam angles are only known for 180/181 and 360/361");
        for (std::size_t k = 0; k < beams; ++k) {
            const double r = number(tok, 2 + k, where, "a range");
            if (!(std::isfinite(r) && r >= 0.0)) throw FormatError(where + ": range " + std::to_string(k) + " is not a finite non-negative number");
            s.ranges_m.push_back(r);
        }
        s.x_m = number(tok, 2 + beams, where, "the pose x");
        s.y_m = number(tok, 3 + beams, where, "the pose y");
        s.theta_rad = number(tok, 4 + beams, where, "the pose theta");
        if (!std::isfinite(s.x_m) || !std::isfinite(s.y_m) || !std::isfinite(s.theta_rad)) throw FormatError(where + ": pose is not finite");
        if (tok.size() > 8 + beams) s.time_s = number(tok, 8 + beams, where, "the time");
        scans.push_back(std::move(s));
    });
    // A file with no FLASER line is not a log this reader can use (another file, or a log whose laser
    // messages are ROBOTLASER1 or RAWLASER): say so rather than return no scans.
    if (scans.empty())
        throw FormatError(name + ": no FLASER line in " + std::to_string(lines) + " lines" +
                          (lines ? " (the first starts with '" + detail::quoted_text(first_message.substr(0, 32)) + "')" : "") +
                          ": not a CARMEN log with FLASER laser messages, the only ones this reader reads");
    return scans;
}

std::vector<TumFrame> parse_tum_association(const std::string& text, const std::string& name, const std::string& dir) {
    std::vector<TumFrame> frames;
    for_each_line(text, [&](const std::vector<std::string>& tok, std::size_t line_no) {
        const std::string where = name + ":" + std::to_string(line_no);
        if (tok.size() != 9) throw FormatError(where + ": expected 'rgb depth tx ty tz qx qy qz qw'");
        TumFrame f;
        f.depth_path = dir + "/" + tok[1];
        const std::size_t slash = tok[1].find('/');
        const std::string stem = tok[1].substr(slash == std::string::npos ? 0 : slash + 1);
        if (stem.size() > 4) detail::parse_double(stem.substr(0, stem.size() - 4), &f.time_s);
        const Vec3 t{number(tok, 2, where, "tx"), number(tok, 3, where, "ty"), number(tok, 4, where, "tz")};
        try {
            f.T_world_camera =
                pose_from_quaternion(t, number(tok, 8, where, "qw"), number(tok, 5, where, "qx"), number(tok, 6, where, "qy"),
                                     number(tok, 7, where, "qz"));
        } catch (const ConfigError& e) {
            throw FormatError(where + ": " + e.what());
        }
        frames.push_back(f);
    });
    return frames;
}

LidarModel CarmenScan::lidar_model() {
    LidarModel model;
    model.sigma_m = 0.05;
    model.sigma_per_m = 0.0;
    model.max_range_m = 40.0;
    model.spurious_rate = 0.02;
    return model;
}

LidarModel CarmenScan::simulation_lidar_model() {
    LidarModel model = lidar_model();
    model.sigma_m = 0.03;
    model.max_range_m = 20.0;
    model.spurious_rate = LidarModel{}.spurious_rate;
    return model;
}

StereoModel TumSequence::depth_model() {
    StereoModel model;
    model.focal_px = 525.0;
    model.baseline_m = 0.075;
    model.sigma_disparity_px = 0.2;
    model.min_range_m = 0.5;
    model.max_range_m = 6.0;
    model.spurious_rate = 0.01;
    return model;
}

TumSequence TumSequence::open(const std::string& dir, const std::string& association) {
    const std::string path = dir + "/" + association;
    TumSequence seq;
    for (const TumFrame& f : parse_tum_association(detail::read_whole_file(path), path, dir))
        if (is_file(f.depth_path)) seq.frames.push_back(f);  // the data set keeps 10 of the sequence's images
    if (seq.frames.empty()) throw FormatError(path + ": no row refers to a depth image present in " + dir);
    return seq;
}

FloatImage TumSequence::depth_m(std::size_t i) const {
    const PngImage png = read_png(frames.at(i).depth_path);
    if (png.channels != 1 || png.bit_depth != 16)
        throw FormatError(frames[i].depth_path + ": expected a 16-bit grey depth image");
    FloatImage d;
    d.width = png.width;
    d.height = png.height;
    d.pixels.resize(png.samples.size());
    for (std::size_t k = 0; k < png.samples.size(); ++k) d.pixels[k] = float(png.samples[k] * depth_scale);
    return d;
}

StereoModel MiddleburyScene::sgbm_model(double max_range_m) const {
    StereoModel model;
    model.focal_px = calib.focal_px;
    model.baseline_m = calib.baseline_m;
    model.sigma_disparity_px = 0.3;
    model.spurious_rate = 0.1;
    model.min_range_m = 0.5;
    model.max_range_m = max_range_m;
    return model;
}

MiddleburyScene MiddleburyScene::open(const std::string& dir) {
    MiddleburyScene s;
    s.dir = dir;
    s.calib = StereoCalibration::read_middlebury(dir + "/calib.txt");
    s.disparity_gt = read_pfm(dir + "/disp0GT.pfm");
    s.mask_nonoccluded = read_png(dir + "/mask0nocc.png");
    s.left_path = dir + "/im0.png";
    s.right_path = dir + "/im1.png";
    if (s.disparity_gt.width != s.mask_nonoccluded.width || s.disparity_gt.height != s.mask_nonoccluded.height)
        throw FormatError(dir + ": disp0GT.pfm and mask0nocc.png differ in size");
    if (s.calib.width && (s.calib.width != s.disparity_gt.width || s.calib.height != s.disparity_gt.height))
        throw FormatError(dir + "/calib.txt: width/height differ from disp0GT.pfm");
    return s;
}

PointCloudXYZ read_xyz(const std::string& path, const InflateLimits& limits) {
    return parse_xyz(read_maybe_compressed(path, limits), path);
}
std::vector<ScanNode> read_scan_graph(const std::string& path) {
    return parse_scan_graph(detail::read_whole_file(path), path);
}
std::vector<CarmenScan> read_carmen(const std::string& path, const InflateLimits& limits) {
    return parse_carmen(read_maybe_compressed(path, limits), path);
}

SensorFrame ScanNode::frame(const LidarModel& lidar) const {
    std::vector<double> world(points_sensor.xyz.size());
    for (std::size_t n = 0; n < points_sensor.size(); ++n) {
        const Vec3 p = T_world_sensor.apply({points_sensor.xyz[3 * n], points_sensor.xyz[3 * n + 1], points_sensor.xyz[3 * n + 2]});
        world[3 * n] = p.x;
        world[3 * n + 1] = p.y;
        world[3 * n + 2] = p.z;
    }
    SensorFrame f = points_frame(std::move(world), T_world_sensor.t, lidar);
    f.T_world_sensor = T_world_sensor;
    f.time_s = double(id);
    return f;
}

SensorFrame CarmenScan::frame(const LidarModel& lidar, double no_return_at_m) const {
    SensorFrame f = points_frame(points_world(no_return_at_m, lidar.max_range_m), origin_world(), lidar);
    const double c = std::cos(theta_rad), s = std::sin(theta_rad);
    f.T_world_sensor.R = {c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0};
    f.time_s = time_s;
    return f;
}

SensorFrame TumSequence::frame(std::size_t i) const {
    SensorFrame f;
    f.kind = FrameKind::DepthImage;
    f.source = frames.at(i).depth_path;
    f.time_s = frames[i].time_s;
    f.T_world_sensor = frames[i].T_world_camera;
    f.image = depth_m(i);
    f.intrinsics = intrinsics;
    f.stereo = depth_model();
    return f;
}

SensorFrame MiddleburyScene::frame(const FloatImage& disparity_px, const StereoModel& model) const {
    SensorFrame f;
    f.kind = FrameKind::DisparityImage;
    f.source = dir;
    f.image = disparity_px;
    f.calibration = calib;
    f.stereo = model;
    return f;
}

}  // namespace sensors
}  // namespace crmap
