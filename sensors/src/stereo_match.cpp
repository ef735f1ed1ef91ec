#include "crmap/sensors/stereo_match.h"

#include <cmath>
#include <limits>

#include "crmap/errors.h"

#if CRMAP_HAVE_OPENCV
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#endif

namespace crmap {
namespace sensors {

#if CRMAP_HAVE_OPENCV

namespace {

cv::Mat grey8(const PngImage& img, const std::string& path) {
    if (img.bit_depth != 8) throw FormatError(path + ": expected an 8-bit image for stereo matching");
    cv::Mat m(img.height, img.width, CV_8UC1);
    for (int y = 0; y < img.height; ++y)
        for (int x = 0; x < img.width; ++x) {
            int v;
            if (img.channels >= 3)  // ITU-R BT.601 luma
                v = int(std::lround(0.299 * img.at(x, y, 0) + 0.587 * img.at(x, y, 1) + 0.114 * img.at(x, y, 2)));
            else
                v = img.at(x, y, 0);
            m.at<unsigned char>(y, x) = static_cast<unsigned char>(v);
        }
    return m;
}

}  // namespace

FloatImage match_stereo_sgbm(const std::string& left_png, const std::string& right_png, int ndisp, const SgbmOptions& o) {
    if (o.block_size < 1 || o.block_size % 2 == 0 || o.block_size > 31)
        throw ConfigError("SgbmOptions.block_size must be odd in [1, 31], got " + std::to_string(o.block_size));
    const int range = o.num_disparities > 0 ? o.num_disparities : ndisp;
    if (range < 1 || range > 1024) throw ConfigError("stereo search range must be in [1, 1024], got " + std::to_string(range));
    const PngImage l = read_png(left_png), r = read_png(right_png);
    if (l.width != r.width || l.height != r.height) throw ConfigError(left_png + " and " + right_png + " differ in size");
    const cv::Mat lm = grey8(l, left_png), rm = grey8(r, right_png);
    const int nd = (range + 15) / 16 * 16, bs = o.block_size;
    auto sgbm = cv::StereoSGBM::create(0, nd, bs, 8 * bs * bs, 32 * bs * bs, 1, 0, o.uniqueness_ratio, o.speckle_window,
                                       o.speckle_range, cv::StereoSGBM::MODE_SGBM_3WAY);
    cv::Mat disp16;
    sgbm->compute(lm, rm, disp16);
    FloatImage out;
    out.width = l.width;
    out.height = l.height;
    out.pixels.resize(std::size_t(l.width) * std::size_t(l.height));
    for (int y = 0; y < l.height; ++y)
        for (int x = 0; x < l.width; ++x) {
            const short d = disp16.at<short>(y, x);  // fixed point, 4 fractional bits; < 0: no match
            out.at(x, y) = d < 0 ? std::numeric_limits<float>::quiet_NaN() : float(d) / 16.0f;
        }
    return out;
}

#else

FloatImage match_stereo_sgbm(const std::string&, const std::string&, int, const SgbmOptions&) {
    throw BackendError("match_stereo_sgbm: this build of crmap has no OpenCV support (install libopencv-calib3d-dev and rebuild)");
}

#endif

}  // namespace sensors
}  // namespace crmap
