#include "ile/eval/chart.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <string>

namespace ile::eval {

namespace {

const cv::Scalar kInk(40, 40, 40);
const cv::Scalar kGrid(225, 225, 225);
// Matplotlib's tab10 colours (BGR), so that ILE's plots read like the thesis's figures.
const cv::Scalar kPalette[] = {{180, 119, 31}, {14, 127, 255}, {44, 160, 44},  {40, 39, 214},  {189, 103, 148},
                               {75, 86, 140},  {194, 119, 227}, {127, 127, 127}, {34, 189, 188}, {207, 190, 23}};
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;

// A "nice" tick step (1, 2 or 5 times a power of ten) giving about `target` ticks over `span`.
double tick_step(double span, int target) {
  const double raw = span / target;
  const double magnitude = std::pow(10.0, std::floor(std::log10(raw)));
  for (double factor : {1.0, 2.0, 5.0})
    if (raw <= factor * magnitude) return factor * magnitude;
  return 10.0 * magnitude;
}

std::string format_tick(double value, double step) {
  char text[32];
  std::snprintf(text, sizeof text, step >= 1 ? "%.0f" : step >= 0.1 ? "%.1f" : "%.2f", value);
  return text;
}

void put_text(cv::Mat& image, const std::string& text, cv::Point origin, double scale, int align = 0) {
  int baseline = 0;
  cv::Size size = cv::getTextSize(text, kFont, scale, 1, &baseline);
  if (align == 1 && size.width > image.cols - 20) {  // a long centred title shrinks to fit
    scale *= double(image.cols - 20) / size.width;
    size = cv::getTextSize(text, kFont, scale, 1, &baseline);
  }
  if (align == 1) origin.x -= size.width / 2;
  if (align == 2) origin.x -= size.width;
  cv::putText(image, text, origin, kFont, scale, kInk, 1, cv::LINE_AA);
}

// `text` drawn vertically, reading upwards, its end at `end` (the bottom of the text).
void put_vertical_text(cv::Mat& image, const std::string& text, cv::Point end, double scale) {
  int baseline = 0;
  const cv::Size size = cv::getTextSize(text, kFont, scale, 1, &baseline);
  cv::Mat strip(size.height + baseline + 4, size.width + 4, CV_8UC3, cv::Scalar(255, 255, 255));
  cv::putText(strip, text, {2, size.height + 2}, kFont, scale, kInk, 1, cv::LINE_AA);
  cv::rotate(strip, strip, cv::ROTATE_90_COUNTERCLOCKWISE);
  cv::Rect target(end.x - strip.cols / 2, end.y - strip.rows, strip.cols, strip.rows);
  target &= cv::Rect(0, 0, image.cols, image.rows);
  if (target.area() == 0) return;
  strip(cv::Rect(0, strip.rows - target.height, target.width, target.height)).copyTo(image(target));
}

int longest_text_width(const std::vector<std::string>& texts, double scale) {
  int width = 0, baseline = 0;
  for (const std::string& text : texts)
    width = std::max(width, cv::getTextSize(text, kFont, scale, 1, &baseline).width);
  return width;
}

}  // namespace

cv::Mat render_line_chart(const ChartSpec& spec, const std::vector<Series>& series) {
  double x_min = INFINITY, x_max = -INFINITY, y_min = spec.y_min, y_max = spec.y_max;
  const bool fit_y = spec.y_max <= spec.y_min;
  if (fit_y) y_min = INFINITY, y_max = -INFINITY;
  for (const Series& s : series) {
    if (s.x.size() != s.y.size() || (!s.band.empty() && s.band.size() != s.y.size()))
      throw std::invalid_argument("series '" + s.name + "': x, y and band differ in length");
    for (std::size_t i = 0; i < s.x.size(); ++i) {
      const double spread = s.band.empty() ? 0 : s.band[i];
      x_min = std::min(x_min, s.x[i]), x_max = std::max(x_max, s.x[i]);
      if (fit_y) y_min = std::min(y_min, s.y[i] - spread), y_max = std::max(y_max, s.y[i] + spread);
    }
  }
  if (!std::isfinite(x_min)) x_min = 0, x_max = 1;
  if (!std::isfinite(y_min)) y_min = 0, y_max = 1;
  if (x_max <= x_min) x_max = x_min + 1;
  if (y_max <= y_min) y_max = y_min + 1;
  if (fit_y) y_min = std::min(y_min, 0.0);

  cv::Mat image(spec.height, spec.width, CV_8UC3, cv::Scalar(255, 255, 255));
  const cv::Rect plot(80, 40, spec.width - 80 - 200, spec.height - 40 - 60);
  const auto to_pixel = [&](double x, double y) {
    return cv::Point(plot.x + static_cast<int>(std::lround((x - x_min) / (x_max - x_min) * plot.width)),
                     plot.y + plot.height - static_cast<int>(std::lround((y - y_min) / (y_max - y_min) * plot.height)));
  };

  const double y_step = tick_step(y_max - y_min, 5);
  for (double y = std::ceil(y_min / y_step) * y_step; y <= y_max + 1e-9; y += y_step) {
    const cv::Point p = to_pixel(x_min, y);
    cv::line(image, p, {plot.x + plot.width, p.y}, kGrid, 1);
    put_text(image, format_tick(y, y_step), {plot.x - 8, p.y + 5}, 0.45, 2);
  }
  const double x_step = std::max(1.0, tick_step(x_max - x_min, 8));
  for (double x = std::ceil(x_min / x_step) * x_step; x <= x_max + 1e-9; x += x_step) {
    const cv::Point p = to_pixel(x, y_min);
    cv::line(image, p, {p.x, plot.y}, kGrid, 1);
    put_text(image, format_tick(x, x_step), {p.x, p.y + 20}, 0.45, 1);
  }
  cv::rectangle(image, plot, kInk, 1);
  put_text(image, spec.title, {spec.width / 2, 25}, 0.6, 1);
  put_text(image, spec.x_label, {plot.x + plot.width / 2, spec.height - 15}, 0.5, 1);
  // Vertical y label: draw horizontally, then rotate into place.
  cv::Mat label(24, plot.height, CV_8UC3, cv::Scalar(255, 255, 255));
  put_text(label, spec.y_label, {plot.height / 2, 17}, 0.5, 1);
  cv::rotate(label, label, cv::ROTATE_90_COUNTERCLOCKWISE);
  label.copyTo(image(cv::Rect(10, plot.y, label.cols, label.rows)));

  // Bands first, blended at a quarter of their colour, so that every line stays visible above them.
  for (std::size_t i = 0; i < series.size(); ++i) {
    const Series& s = series[i];
    if (s.band.empty() || s.x.size() < 2) continue;
    std::vector<cv::Point> outline;
    for (std::size_t j = 0; j < s.x.size(); ++j) outline.push_back(to_pixel(s.x[j], std::min(y_max, s.y[j] + s.band[j])));
    for (std::size_t j = s.x.size(); j-- > 0;) outline.push_back(to_pixel(s.x[j], std::max(y_min, s.y[j] - s.band[j])));
    cv::Mat layer = image.clone();
    cv::fillPoly(layer, std::vector<std::vector<cv::Point>>{outline}, kPalette[i % (sizeof kPalette / sizeof kPalette[0])],
                 cv::LINE_AA);
    cv::addWeighted(layer, 0.25, image, 0.75, 0, image);
  }
  for (std::size_t i = 0; i < series.size(); ++i) {
    const cv::Scalar colour = kPalette[i % (sizeof kPalette / sizeof kPalette[0])];
    const Series& s = series[i];
    for (std::size_t j = 0; j < s.x.size(); ++j) {
      const cv::Point p = to_pixel(s.x[j], s.y[j]);
      cv::circle(image, p, 3, colour, cv::FILLED, cv::LINE_AA);
      if (j > 0) cv::line(image, to_pixel(s.x[j - 1], s.y[j - 1]), p, colour, 2, cv::LINE_AA);
    }
    const int legend_y = plot.y + 10 + static_cast<int>(i) * 22;
    cv::line(image, {plot.x + plot.width + 15, legend_y}, {plot.x + plot.width + 40, legend_y}, colour, 2,
             cv::LINE_AA);
    put_text(image, s.name, {plot.x + plot.width + 48, legend_y + 5}, 0.45);
  }
  return image;
}

cv::Mat render_bar_chart(const ChartSpec& spec, const std::vector<std::string>& names,
                         const std::vector<double>& values) {
  if (names.size() != values.size()) throw std::invalid_argument("bar chart: names and values differ in length");
  double y_min = spec.y_min, y_max = spec.y_max;
  if (y_max <= y_min) {
    y_min = 0, y_max = 1;
    for (double v : values) y_max = std::max(y_max, v);
  }
  const double name_scale = 0.4;
  const int name_height = std::min(220, longest_text_width(names, name_scale) + 12);
  const int width = std::max(spec.width, 100 + 14 * static_cast<int>(names.size()));
  const int height = spec.height + name_height;
  cv::Mat image(height, width, CV_8UC3, cv::Scalar(255, 255, 255));
  const cv::Rect plot(80, 40, width - 80 - 20, spec.height - 40 - 20);
  const auto to_y = [&](double y) {
    const double share = (std::clamp(y, y_min, y_max) - y_min) / (y_max - y_min);
    return plot.y + plot.height - static_cast<int>(std::lround(share * plot.height));
  };
  const double y_step = tick_step(y_max - y_min, 5);
  for (double y = std::ceil(y_min / y_step) * y_step; y <= y_max + 1e-9; y += y_step) {
    cv::line(image, {plot.x, to_y(y)}, {plot.x + plot.width, to_y(y)}, kGrid, 1);
    put_text(image, format_tick(y, y_step), {plot.x - 8, to_y(y) + 5}, 0.45, 2);
  }
  const double slot = names.empty() ? 0 : double(plot.width) / double(names.size());
  for (std::size_t i = 0; i < names.size(); ++i) {
    const int left = plot.x + static_cast<int>(std::lround(i * slot + slot * 0.15));
    const int right = plot.x + static_cast<int>(std::lround((i + 1) * slot - slot * 0.15));
    cv::rectangle(image, cv::Point(left, to_y(values[i])), cv::Point(std::max(left, right), to_y(y_min)), kPalette[0],
                  cv::FILLED);
    put_vertical_text(image, names[i], {(left + right) / 2, plot.y + plot.height + name_height}, name_scale);
  }
  cv::rectangle(image, plot, kInk, 1);
  put_text(image, spec.title, {width / 2, 25}, 0.6, 1);
  cv::Mat label(24, plot.height, CV_8UC3, cv::Scalar(255, 255, 255));
  put_text(label, spec.y_label, {plot.height / 2, 17}, 0.5, 1);
  cv::rotate(label, label, cv::ROTATE_90_COUNTERCLOCKWISE);
  label.copyTo(image(cv::Rect(10, plot.y, label.cols, label.rows)));
  return image;
}

cv::Mat render_heatmap(const HeatmapSpec& spec, const std::vector<std::vector<std::optional<double>>>& values,
                       const std::vector<std::vector<std::string>>& text) {
  const std::size_t rows = values.size(), columns = values.empty() ? spec.columns.size() : values.front().size();
  for (const auto& row : values)
    if (row.size() != columns) throw std::invalid_argument("heatmap '" + spec.title + "': rows differ in length");
  if (spec.rows.size() != rows || spec.columns.size() != columns)
    throw std::invalid_argument("heatmap '" + spec.title + "': names do not match the values' shape");
  if (!text.empty() && (text.size() != rows || (rows && text.front().size() != columns)))
    throw std::invalid_argument("heatmap '" + spec.title + "': text does not match the values' shape");
  // Cells shrink with the grid's size so that a 391-step run still fits a page.
  const int cell = std::clamp(720 / static_cast<int>(std::max<std::size_t>({rows, columns, 1})), 2, 48);
  const double name_scale = 0.4;
  const std::size_t name_every = static_cast<std::size_t>(std::max(1, 14 / cell + (14 % cell != 0)));
  const int left = 40 + std::min(200, longest_text_width(spec.rows, name_scale) + 10);
  const int top = 60;
  const int bottom = 30 + std::min(200, longest_text_width(spec.columns, name_scale) + 10);
  const int grid_width = cell * static_cast<int>(columns), grid_height = cell * static_cast<int>(rows);
  const int scale_width = 70;
  cv::Mat image(top + std::max(grid_height, 100) + bottom, std::max(360, left + grid_width + 20 + scale_width), CV_8UC3,
                cv::Scalar(255, 255, 255));
  cv::Mat ramp(1, 256, CV_8UC1);
  for (int v = 0; v < 256; ++v) ramp.at<unsigned char>(0, v) = static_cast<unsigned char>(v);
  cv::Mat colours;
  cv::applyColorMap(ramp, colours, cv::COLORMAP_VIRIDIS);
  const auto colour_of = [&](double v) {
    const int index = static_cast<int>(std::lround(255 * std::clamp(v, 0.0, 1.0)));
    const cv::Vec3b c = colours.at<cv::Vec3b>(0, index);
    return cv::Scalar(c[0], c[1], c[2]);
  };
  const bool annotate = !text.empty() && cell >= 26;
  for (std::size_t r = 0; r < rows; ++r)
    for (std::size_t c = 0; c < columns; ++c) {
      const cv::Rect box(left + static_cast<int>(c) * cell, top + static_cast<int>(r) * cell, cell, cell);
      if (!values[r][c]) continue;
      cv::rectangle(image, box, colour_of(*values[r][c]), cv::FILLED);
      if (annotate && !text[r][c].empty()) {
        int baseline = 0;
        const double scale = 0.33;
        const cv::Size size = cv::getTextSize(text[r][c], kFont, scale, 1, &baseline);
        const cv::Scalar ink = *values[r][c] > 0.6 ? kInk : cv::Scalar(255, 255, 255);
        cv::putText(image, text[r][c], {box.x + (cell - size.width) / 2, box.y + (cell + size.height) / 2}, kFont,
                    scale, ink, 1, cv::LINE_AA);
      }
    }
  cv::rectangle(image, cv::Rect(left - 1, top - 1, grid_width + 2, grid_height + 2), kInk, 1);
  for (std::size_t r = 0; r < rows; r += name_every)
    put_text(image, spec.rows[r], {left - 6, top + static_cast<int>(r) * cell + cell / 2 + 5}, name_scale, 2);
  for (std::size_t c = 0; c < columns; c += name_every)
    put_vertical_text(image, spec.columns[c],
                      {left + static_cast<int>(c) * cell + cell / 2, top + grid_height + bottom - 26}, name_scale);
  put_text(image, spec.title, {image.cols / 2, 25}, 0.6, 1);
  put_text(image, spec.column_label, {left + grid_width / 2, image.rows - 8}, 0.5, 1);
  cv::Mat label(24, std::max(grid_height, 1), CV_8UC3, cv::Scalar(255, 255, 255));
  put_text(label, spec.row_label, {label.cols / 2, 17}, 0.5, 1);
  cv::rotate(label, label, cv::ROTATE_90_COUNTERCLOCKWISE);
  label.copyTo(image(cv::Rect(8, top, label.cols, label.rows)));
  // The colour scale, 0 at the bottom and 1 at the top.
  const cv::Rect bar(left + grid_width + 20, top, 14, std::max(grid_height, 100));
  if (bar.y + bar.height <= image.rows && bar.x + bar.width + 40 <= image.cols) {
    for (int y = 0; y < bar.height; ++y)
      cv::line(image, {bar.x, bar.y + y}, {bar.x + bar.width, bar.y + y}, colour_of(1.0 - double(y) / bar.height), 1);
    cv::rectangle(image, bar, kInk, 1);
    put_text(image, "1", {bar.x + bar.width + 4, bar.y + 10}, 0.4);
    put_text(image, "0", {bar.x + bar.width + 4, bar.y + bar.height}, 0.4);
  }
  return image;
}

}  // namespace ile::eval
