#include "ile/eval/chart.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>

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

}  // namespace

cv::Mat render_line_chart(const ChartSpec& spec, const std::vector<Series>& series) {
  double x_min = INFINITY, x_max = -INFINITY, y_min = spec.y_min, y_max = spec.y_max;
  const bool fit_y = spec.y_max <= spec.y_min;
  if (fit_y) y_min = INFINITY, y_max = -INFINITY;
  for (const Series& s : series) {
    if (s.x.size() != s.y.size()) throw std::invalid_argument("series '" + s.name + "': x and y differ in length");
    for (std::size_t i = 0; i < s.x.size(); ++i) {
      x_min = std::min(x_min, s.x[i]), x_max = std::max(x_max, s.x[i]);
      if (fit_y) y_min = std::min(y_min, s.y[i]), y_max = std::max(y_max, s.y[i]);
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

}  // namespace ile::eval
