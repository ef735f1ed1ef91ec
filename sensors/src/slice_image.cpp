#include "crmap/sensors/slice_image.h"

#include "crmap/sensors/export.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <vector>

#if CRMAP_HAVE_OPENCV
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#endif

namespace crmap {
namespace sensors {

namespace {

// The std panel's colours: the exports' viridis (export.h).
void viridis(double t, std::uint8_t* rgb) {
    const auto c = viridis_rgb(t);
    std::copy(c.begin(), c.end(), rgb);
}

// Mean occupancy as grey: 0 (free) white, 1 (occupied) black.
std::uint8_t mean_grey(double mean) { return std::uint8_t(std::lround(255.0 * (1.0 - std::clamp(mean, 0.0, 1.0)))); }

// The voxel layer of the slice: its extent in voxel indices and each voxel's mean and σ, top row first.
struct SliceGrid {
    int k = 0, i0 = 0, j0 = 0, w = 0, h = 0;
    std::vector<float> mean, sd;
};

SliceGrid sample_slice(const crmap::Map& map, double z_m) {
    SliceGrid g;
    g.k = map.index_of({0.0, 0.0, z_m}).k;
    int i0 = std::numeric_limits<int>::max(), i1 = std::numeric_limits<int>::min(), j0 = i0, j1 = i1;
    map.for_each_voxel([&](const crmap::VoxelView& v) {
        if (v.index.k != g.k) return;
        i0 = std::min(i0, v.index.i);
        i1 = std::max(i1, v.index.i);
        j0 = std::min(j0, v.index.j);
        j1 = std::max(j1, v.index.j);
    });
    if (i0 > i1) return g;  // nothing at that height
    g.i0 = i0;
    g.j0 = j0;
    g.w = i1 - i0 + 1;
    g.h = j1 - j0 + 1;
    std::vector<double> pts;
    pts.reserve(std::size_t(g.w) * std::size_t(g.h) * 3);
    for (int j = j1; j >= j0; --j)
        for (int i = i0; i <= i1; ++i) {
            const crmap::Vec3 c = map.center_of({i, j, g.k});
            pts.insert(pts.end(), {c.x, c.y, c.z});
        }
    const std::size_t n = pts.size() / 3;
    g.mean.resize(n);
    g.sd.resize(n);
    map.mean(crmap::PointSpan(pts.data(), n), g.mean.data());
    map.std(crmap::PointSpan(pts.data(), n), g.sd.data());
    return g;
}

// Paints the two panels' voxels into `img` (3 bytes per pixel, `stride` bytes per row).
void paint_panels(const SliceGrid& g, double prior_std, const SliceLayout& L, std::uint8_t* img, std::size_t stride) {
    const int s = L.pixels_per_voxel;
    for (int y = 0; y < g.h; ++y)
        for (int x = 0; x < g.w; ++x) {
            const std::size_t idx = std::size_t(y) * std::size_t(g.w) + std::size_t(x);
            const std::uint8_t grey = mean_grey(g.mean[idx]);
            std::uint8_t c[3];
            viridis(g.sd[idx] / prior_std, c);
            for (int dy = 0; dy < s; ++dy) {
                std::uint8_t* pm = img + std::size_t(L.mean_panel.y + y * s + dy) * stride + std::size_t(L.mean_panel.x + x * s) * 3;
                std::uint8_t* ps = img + std::size_t(L.std_panel.y + y * s + dy) * stride + std::size_t(L.std_panel.x + x * s) * 3;
                for (int dx = 0; dx < s; ++dx) {
                    pm[3 * dx] = pm[3 * dx + 1] = pm[3 * dx + 2] = grey;
                    std::memcpy(ps + 3 * dx, c, 3);
                }
            }
        }
}

// Whole pixels per voxel that keep `panels_w` voxels (both panels) within `room_w` pixels and one
// panel's `h` voxels within `room_h`; at least 1.
int pixels_per_voxel(int panels_w, int h, int room_w, int room_h) {
    return std::max(1, std::min(room_w / std::max(1, panels_w), room_h / std::max(1, h)));
}

void set_extent(const crmap::Map& map, const SliceGrid& g, SliceLayout& L) {
    const double vs = map.voxel_size_m();
    L.voxels_x = g.w;
    L.voxels_y = g.h;
    L.z_m = map.center_of({0, 0, g.k}).z;
    // Voxel (i, j) is centred on (i s, j s) and spans half a voxel either side.
    L.x_min_m = (g.i0 - 0.5) * vs;
    L.x_max_m = (g.i0 + g.w - 0.5) * vs;
    L.y_min_m = (g.j0 - 0.5) * vs;
    L.y_max_m = (g.j0 + g.h - 0.5) * vs;
    L.std_bar_max = map.prior_std();
}

// The plain picture of builds without OpenCV: the two panels side by side, 8 px apart, nothing else.
[[maybe_unused]] SliceImage render_plain(const crmap::Map& map, const SliceGrid& g, const SliceOptions& opt) {
    SliceImage out;
    SliceLayout& L = out.layout;
    const int gap = 8;
    set_extent(map, g, L);
    L.pixels_per_voxel = pixels_per_voxel(2 * g.w, g.h, opt.max_width_px - gap, opt.max_panel_height_px);
    const int s = L.pixels_per_voxel, pw = g.w * s, ph = g.h * s;
    L.mean_panel = {0, 0, pw, ph};
    L.std_panel = {pw + gap, 0, pw, ph};
    out.image = RgbImage(2 * pw + gap, ph, 255);
    L.width_px = out.image.width;
    L.height_px = out.image.height;
    paint_panels(g, map.prior_std(), L, out.image.rgb.data(), std::size_t(out.image.width) * 3);
    return out;
}

#if CRMAP_HAVE_OPENCV

// The annotated figure, drawn with OpenCV's imgproc on an RGB cv::Mat (cv::Scalar is (r, g, b) here).
const int kFont = cv::FONT_HERSHEY_SIMPLEX;
const cv::Scalar kBlack(0, 0, 0), kWhite(255, 255, 255), kDarkGrey(70, 70, 70), kPath(228, 26, 28);

enum class Align { left, center, right };

// Text with its baseline at y; x is its left end, centre or right end.
void text(cv::Mat& img, const std::string& s, int x, int y, double size, Align a = Align::left,
          const cv::Scalar& colour = kBlack, int thickness = 1) {
    int base = 0;
    const cv::Size sz = cv::getTextSize(s, kFont, size, thickness, &base);
    const int x0 = a == Align::left ? x : a == Align::center ? x - sz.width / 2 : x - sz.width;
    cv::putText(img, s, {x0, y}, kFont, size, colour, thickness, cv::LINE_AA);
}

int text_height(double size, int thickness = 1) {
    int base = 0;
    return cv::getTextSize("0", kFont, size, thickness, &base).height;
}

// Text read bottom to top (a y axis label), centred on (cx, cy).
void vertical_text(cv::Mat& img, const std::string& s, int cx, int cy, double size) {
    int base = 0;
    const cv::Size sz = cv::getTextSize(s, kFont, size, 1, &base);
    cv::Mat strip(sz.height + base + 4, sz.width + 4, img.type(), kWhite);
    cv::putText(strip, s, {2, sz.height + 2}, kFont, size, kBlack, 1, cv::LINE_AA);
    cv::Mat up;
    cv::rotate(strip, up, cv::ROTATE_90_COUNTERCLOCKWISE);
    const cv::Rect r(cx - up.cols / 2, cy - up.rows / 2, up.cols, up.rows);
    if ((r & cv::Rect(0, 0, img.cols, img.rows)) == r) up.copyTo(img(r));
}

// Round tick positions covering [lo, hi]: the step of 1, 2 or 5 × 10^n whose tick count is nearest
// `target`.
std::vector<double> nice_ticks(double lo, double hi, int target, double* step_out) {
    if (!(hi > lo)) {
        *step_out = 1.0;
        return {lo};
    }
    const double raw = (hi - lo) / std::max(1, target);
    const double mag = std::pow(10.0, std::floor(std::log10(raw)));
    double step = mag;
    for (double m : {2.0, 5.0, 10.0})
        if (std::fabs((hi - lo) / (m * mag) - target) < std::fabs((hi - lo) / step - target)) step = m * mag;
    std::vector<double> ticks;
    for (double v = std::ceil(lo / step - 1e-9) * step; v <= hi + 1e-9 * step; v += step)
        ticks.push_back(std::fabs(v) < 1e-9 * step ? 0.0 : v);
    *step_out = step;
    return ticks;
}

// The largest 1, 2 or 5 × 10^n not above `limit`.
double nice_below(double limit) {
    const double mag = std::pow(10.0, std::floor(std::log10(limit)));
    for (double m : {5.0, 2.0, 1.0})
        if (m * mag <= limit) return m * mag;
    return mag;
}

std::string number(double v, double step) {
    const int decimals = std::max(0, int(-std::floor(std::log10(step) + 1e-9)));
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
    return buf;
}

std::string fixed(double v, int decimals) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
    return buf;
}

cv::Rect cv_rect(const PixelRect& r) { return {r.x, r.y, r.width, r.height}; }

// A panel's frame, ticks and tick labels in metres, and axis labels.
void draw_axes(cv::Mat& img, const SliceLayout& L, const PixelRect& p) {
    cv::rectangle(img, {p.x - 1, p.y - 1}, {p.x + p.width, p.y + p.height}, kBlack, 1);
    const double tick_size = 0.5;
    const int th = text_height(tick_size);
    double step = 0;
    for (double v : nice_ticks(L.x_min_m, L.x_max_m, std::max(2, p.width / 110), &step)) {
        const int x = p.x + int(std::lround((v - L.x_min_m) / (L.x_max_m - L.x_min_m) * p.width));
        cv::line(img, {x, p.y + p.height}, {x, p.y + p.height + 6}, kBlack, 1);
        text(img, number(v, step), x, p.y + p.height + 10 + th, tick_size, Align::center);
    }
    text(img, "x (m)", p.x + p.width / 2, p.y + p.height + 20 + 2 * th + 6, 0.55, Align::center);
    int widest = 0;
    for (double v : nice_ticks(L.y_min_m, L.y_max_m, std::max(2, p.height / 90), &step)) {
        const int y = p.y + int(std::lround((L.y_max_m - v) / (L.y_max_m - L.y_min_m) * p.height));
        cv::line(img, {p.x - 7, y}, {p.x - 1, y}, kBlack, 1);
        const std::string s = number(v, step);
        int base = 0;
        widest = std::max(widest, cv::getTextSize(s, kFont, tick_size, 1, &base).width);
        text(img, s, p.x - 10, y + th / 2, tick_size, Align::right);
    }
    vertical_text(img, "y (m)", p.x - 10 - widest - 14, p.y + p.height / 2, 0.55);
}

// A white box in the lower left of the panel holding a bar of a round length in metres.
void draw_scale_bar(cv::Mat& img, const SliceLayout& L, const PixelRect& p) {
    const double px_per_m = p.width / (L.x_max_m - L.x_min_m);
    const double len_m = nice_below(0.2 * (L.x_max_m - L.x_min_m));
    const int len_px = int(std::lround(len_m * px_per_m));
    const std::string label = (len_m < 1 ? fixed(len_m, len_m < 0.1 ? 2 : 1) : fixed(len_m, 0)) + " m";
    const int th = text_height(0.5);
    const cv::Rect box(p.x + 10, p.y + p.height - 10 - (th + 26), len_px + 24, th + 26);
    if (box.x + box.width > p.x + p.width || box.y < p.y) return;  // the panel is too small for one
    cv::rectangle(img, box, kWhite, cv::FILLED);
    cv::rectangle(img, box, kBlack, 1);
    const int x0 = box.x + 12, x1 = x0 + len_px, yb = box.y + box.height - 8;
    cv::rectangle(img, {x0, yb - 3}, {x1, yb}, kBlack, cv::FILLED);
    cv::line(img, {x0, yb - 8}, {x0, yb}, kBlack, 1);
    cv::line(img, {x1, yb - 8}, {x1, yb}, kBlack, 1);
    text(img, label, (x0 + x1) / 2, yb - 8, 0.5, Align::center);
}

// The sensor path over a panel: a line through the positions, a circle at the first, a square at the last.
void draw_path(cv::Mat& img, const SliceLayout& L, const PixelRect& p, const std::vector<crmap::Vec3>& path) {
    if (path.empty()) return;
    cv::Mat roi = img(cv_rect(p));  // drawing is clipped to the panel
    const int shift = 4;            // sub-pixel coordinates: 1/16 pixel
    std::vector<cv::Point> pts;
    for (const auto& q : path)
        pts.emplace_back(int(std::lround((q.x - L.x_min_m) / (L.x_max_m - L.x_min_m) * p.width * 16)),
                         int(std::lround((L.y_max_m - q.y) / (L.y_max_m - L.y_min_m) * p.height * 16)));
    cv::polylines(roi, pts, false, kWhite, 4, cv::LINE_AA, shift);
    cv::polylines(roi, pts, false, kPath, 2, cv::LINE_AA, shift);
    cv::circle(roi, pts.front(), 7 * 16, kWhite, cv::FILLED, cv::LINE_AA, shift);
    cv::circle(roi, pts.front(), 5 * 16, kPath, cv::FILLED, cv::LINE_AA, shift);
    const cv::Point e(pts.back().x / 16, pts.back().y / 16);
    cv::rectangle(roi, e - cv::Point(6, 6), e + cv::Point(6, 6), kWhite, cv::FILLED);
    cv::rectangle(roi, e - cv::Point(4, 4), e + cv::Point(4, 4), kPath, cv::FILLED);
}

// A downward triangle touching the top of a colour bar at x, with a label above it.
void bar_marker(cv::Mat& img, int x, int bar_top, const std::string& label, Align a) {
    const std::vector<cv::Point> tri{{x - 6, bar_top - 11}, {x + 6, bar_top - 11}, {x, bar_top - 1}};
    cv::fillConvexPoly(img, tri, kBlack, cv::LINE_AA);
    text(img, label, a == Align::left ? x - 6 : a == Align::right ? x + 6 : x, bar_top - 16, 0.5, a);
}

// A horizontal colour bar: the colour of value t ∈ [0, 1] from left to right, framed, with ticks below.
template <class Colour>
void draw_colorbar(cv::Mat& img, const PixelRect& r, Colour colour, double v_max, const std::string& title) {
    for (int c = 0; c < r.width; ++c) {
        std::uint8_t rgb[3];
        colour(r.width > 1 ? double(c) / double(r.width - 1) : 0.0, rgb);
        cv::line(img, {r.x + c, r.y}, {r.x + c, r.y + r.height - 1}, cv::Scalar(rgb[0], rgb[1], rgb[2]), 1);
    }
    cv::rectangle(img, {r.x - 1, r.y - 1}, {r.x + r.width, r.y + r.height}, kBlack, 1);
    const int th = text_height(0.5);
    double step = 0;
    for (double v : nice_ticks(0.0, v_max, std::max(2, r.width / 120), &step)) {
        const int x = r.x + int(std::lround(v / v_max * (r.width - 1)));
        cv::line(img, {x, r.y + r.height}, {x, r.y + r.height + 5}, kBlack, 1);
        text(img, number(v, step), x, r.y + r.height + 9 + th, 0.5, Align::center);
    }
    text(img, title, r.x + r.width / 2, r.y + r.height + 2 * th + 24, 0.55, Align::center);
}

// `s` broken at spaces into lines no wider than `width_px` (a longer word stands alone).
std::vector<std::string> wrap(const std::string& s, int width_px, double size, int thickness = 1) {
    std::vector<std::string> lines;
    std::string line, word;
    int base = 0;
    const auto fits = [&](const std::string& t) { return cv::getTextSize(t, kFont, size, thickness, &base).width <= width_px; };
    std::size_t pos = 0;
    while (pos <= s.size()) {
        const std::size_t sp = std::min(s.find(' ', pos), s.size());
        word = s.substr(pos, sp - pos);
        if (line.empty()) line = word;
        else if (fits(line + " " + word)) line += " " + word;
        else {
            lines.push_back(line);
            line = word;
        }
        pos = sp + 1;
    }
    if (!line.empty()) lines.push_back(line);
    return lines;
}

SliceImage render_annotated(const crmap::Map& map, const SliceGrid& g, const SliceOptions& opt) {
    SliceImage out;
    SliceLayout& L = out.layout;
    L.annotated = true;
    set_extent(map, g, L);
    const double prior_mean = map.prior_mean(), prior_std = map.prior_std();
    // Horizontal: left of each panel its y ticks and label; each panel centred in a slot at least
    // min_slot wide so that the titles and colour bars of a narrow slice still fit.
    const int left = 90, right = 30, min_slot = 460, text_x = 30;
    L.pixels_per_voxel = pixels_per_voxel(2 * g.w, g.h, opt.max_width_px - 2 * left - right, opt.max_panel_height_px);
    const int s = L.pixels_per_voxel, pw = g.w * s, ph = g.h * s, slot = std::max(pw, min_slot);
    L.width_px = 2 * left + 2 * slot + right;
    const int text_w = L.width_px - 2 * text_x;

    // Vertical: the title, the panel titles, the panels, their x axes, the colour bars, the caption.
    const std::string layer =
        "voxel layer centred at z = " + fixed(L.z_m, 2) + " m (" + fixed(map.voxel_size_m(), 2) + " m voxels)";
    const std::vector<std::string> title = opt.title.empty() ? std::vector<std::string>{} : wrap(opt.title, text_w, 0.75, 2);
    std::vector<std::string> caption;
    for (const std::string& par :
         {"Left: the mean occupancy of each voxel in the " + layer + "; grey = the prior, i.e. never crossed by a ray.",
          std::string("Right: sigma = the standard deviation of each voxel's occupancy histogram (the raw histogram "
                      "sigma the map reports, not rescaled to a Bernoulli std).")})
        for (auto& l : wrap(par, text_w, 0.5)) caption.push_back(l);
    const int legend_indent = 52;
    const std::vector<std::string> legend =
        opt.sensor_path_world.empty()
            ? std::vector<std::string>{}
            : wrap("sensor path: the " + std::to_string(opt.sensor_path_world.size()) +
                       " sensor positions integrated, in order, projected on the slice plane (circle: first, square: last)",
                   text_w - legend_indent, 0.5);
    const int title_line = 34, panel_title = 40, caption_line = 24;
    const int top = 14 + int(title.size()) * title_line + panel_title;
    const int bar_y = top + ph + 64 + 28;
    const int caption_y = bar_y + 106;
    L.height_px = caption_y + int(caption.size() + legend.size()) * caption_line;

    const int mean_slot_x = left, std_slot_x = 2 * left + slot;
    L.mean_panel = {mean_slot_x + (slot - pw) / 2, top, pw, ph};
    L.std_panel = {std_slot_x + (slot - pw) / 2, top, pw, ph};
    L.mean_colorbar = {mean_slot_x, bar_y, slot, 18};
    L.std_colorbar = {std_slot_x, bar_y, slot, 18};
    L.std_bar_max = prior_std;
    L.path_rgb = {{std::uint8_t(kPath[0]), std::uint8_t(kPath[1]), std::uint8_t(kPath[2])}};
    L.path_points = opt.sensor_path_world.size();

    cv::Mat img(L.height_px, L.width_px, CV_8UC3, kWhite);
    paint_panels(g, prior_std, L, img.data, img.step);

    for (std::size_t i = 0; i < title.size(); ++i) text(img, title[i], text_x, 34 + int(i) * title_line, 0.75, Align::left, kBlack, 2);
    text(img, "Mean occupancy", mean_slot_x + slot / 2, top - 14, 0.65, Align::center);
    text(img, "Std sigma (raw histogram sigma)", std_slot_x + slot / 2, top - 14, 0.65, Align::center);
    for (const PixelRect* p : {&L.mean_panel, &L.std_panel}) {
        draw_axes(img, L, *p);
        draw_path(img, L, *p, opt.sensor_path_world);
    }
    draw_scale_bar(img, L, L.mean_panel);

    draw_colorbar(img, L.mean_colorbar, [](double t, std::uint8_t* c) { c[0] = c[1] = c[2] = mean_grey(t); }, 1.0,
                  "mean occupancy: 0 = free (white), 1 = occupied (black)");
    const int mx = L.mean_colorbar.x + int(std::lround(prior_mean * (slot - 1)));
    bar_marker(img, mx, bar_y, "prior " + fixed(prior_mean, 3) + " (never seen)", prior_mean < 0.5 ? Align::left : Align::right);
    draw_colorbar(img, L.std_colorbar, [](double t, std::uint8_t* c) { viridis(t, c); }, prior_std,
                  "sigma of the occupancy histogram (raw), 0 = certain");
    bar_marker(img, L.std_colorbar.x + slot - 1, bar_y, "prior sigma " + fixed(prior_std, 3), Align::right);

    int y = caption_y;
    for (const auto& l : caption) {
        text(img, l, text_x, y, 0.5, Align::left, kDarkGrey);
        y += caption_line;
    }
    if (!legend.empty()) {
        const int lx = text_x + 6;
        cv::line(img, {lx, y - 5}, {lx + 34, y - 5}, kPath, 2, cv::LINE_AA);
        cv::circle(img, {lx, y - 5}, 5, kPath, cv::FILLED, cv::LINE_AA);
        cv::rectangle(img, {lx + 30, y - 9}, {lx + 38, y - 1}, kPath, cv::FILLED);
        for (const auto& l : legend) {
            text(img, l, text_x + legend_indent, y, 0.5, Align::left, kDarkGrey);
            y += caption_line;
        }
    }

    out.image = RgbImage(L.width_px, L.height_px);
    for (int r = 0; r < L.height_px; ++r)
        std::memcpy(&out.image.rgb[std::size_t(r) * std::size_t(L.width_px) * 3], img.ptr(r), std::size_t(L.width_px) * 3);
    return out;
}

#endif  // CRMAP_HAVE_OPENCV

}  // namespace

bool slice_figure_annotated() { return CRMAP_HAVE_OPENCV != 0; }

SliceImage render_slice(const crmap::Map& map, const SliceOptions& options) {
    const SliceGrid g = sample_slice(map, options.z_m);
    if (g.w == 0) {
        SliceImage out;
        out.image = RgbImage(16, 8, 255);
        out.layout.width_px = 16;
        out.layout.height_px = 8;
        out.layout.z_m = map.center_of({0, 0, g.k}).z;
        out.layout.std_bar_max = map.prior_std();
        return out;
    }
#if CRMAP_HAVE_OPENCV
    return render_annotated(map, g, options);
#else
    return render_plain(map, g, options);
#endif
}

}  // namespace sensors
}  // namespace crmap
