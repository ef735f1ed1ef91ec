// Dense stereo matching of rectified pairs with OpenCV's semi-global block matching (StereoSGBM), so
// that stereo experiments use real matching errors. Available when crmap was built with OpenCV
// (Debian libopencv-calib3d-dev); otherwise match_stereo_sgbm throws BackendError.
#pragma once

#include <string>

#include "crmap/sensors/image.h"

namespace crmap {
namespace sensors {

struct SgbmOptions {
    int num_disparities = 0;  ///< search range (px), rounded up to a multiple of 16; 0: the calibration's ndisp
    int block_size = 5;       ///< odd matching window (px)
    int uniqueness_ratio = 10;
    int speckle_window = 100;
    int speckle_range = 2;
};

/// Disparity (px) of the left image of a rectified pair (8-bit PNGs, grey or colour), NaN where the
/// matcher found none. Throws IoError / FormatError for bad images, ConfigError for bad options or
/// images of different sizes, BackendError without OpenCV.
FloatImage match_stereo_sgbm(const std::string& left_png, const std::string& right_png, int ndisp,
                             const SgbmOptions& options = SgbmOptions{});

}  // namespace sensors
}  // namespace crmap
