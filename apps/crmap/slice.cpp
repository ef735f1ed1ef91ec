#include "slice.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace crmap_cli {

namespace {

// Viridis at five stops, linearly interpolated.
void viridis(double t, std::uint8_t* rgb) {
    static const double stops[5][3] = {{68, 1, 84}, {59, 82, 139}, {33, 145, 140}, {94, 201, 98}, {253, 231, 37}};
    t = std::clamp(t, 0.0, 1.0) * 4.0;
    const int i = std::min(int(t), 3);
    const double f = t - i;
    for (int c = 0; c < 3; ++c) rgb[c] = std::uint8_t(std::lround(stops[i][c] * (1 - f) + stops[i + 1][c] * f));
}

}  // namespace

RgbImage render_slice(const crmap::Map& map, double z_m, int scale) {
    const int k = map.index_of({0.0, 0.0, z_m}).k;
    int i0 = std::numeric_limits<int>::max(), i1 = std::numeric_limits<int>::min(), j0 = i0, j1 = i1;
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        if (v.index.k != k) return;
        i0 = std::min(i0, v.index.i);
        i1 = std::max(i1, v.index.i);
        j0 = std::min(j0, v.index.j);
        j1 = std::max(j1, v.index.j);
    });
    if (i0 > i1) return RgbImage(2 * scale + 8, scale, 255);  // nothing at that height
    const int w = i1 - i0 + 1, h = j1 - j0 + 1, gap = 8;
    std::vector<double> pts;
    pts.reserve(std::size_t(w) * std::size_t(h) * 3);
    for (int j = j1; j >= j0; --j)
        for (int i = i0; i <= i1; ++i) {
            const crmap::Vec3 c = map.center_of({i, j, k});
            pts.insert(pts.end(), {c.x, c.y, c.z});
        }
    const std::size_t n = pts.size() / 3;
    std::vector<float> mean(n), sd(n);
    map.mean(crmap::PointSpan(pts.data(), n), mean.data());
    map.std(crmap::PointSpan(pts.data(), n), sd.data());
    RgbImage img(2 * w * scale + gap, h * scale, 255);
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
            const std::size_t idx = std::size_t(y) * std::size_t(w) + std::size_t(x);
            const auto grey = std::uint8_t(std::lround(255.0 * (1.0 - std::clamp(double(mean[idx]), 0.0, 1.0))));
            std::uint8_t c[3];
            viridis(sd[idx] / map.prior_std(), c);
            for (int dy = 0; dy < scale; ++dy)
                for (int dx = 0; dx < scale; ++dx) {
                    img.set(x * scale + dx, y * scale + dy, grey, grey, grey);
                    img.set(w * scale + gap + x * scale + dx, y * scale + dy, c[0], c[1], c[2]);
                }
        }
    return img;
}

}  // namespace crmap_cli
