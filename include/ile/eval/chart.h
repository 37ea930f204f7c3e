#pragma once
#include <opencv2/core/mat.hpp>

#include <string>
#include <vector>

namespace ile::eval {

struct Series {
  std::string name;
  std::vector<double> x;
  std::vector<double> y;
};

struct ChartSpec {
  std::string title;
  std::string x_label;
  std::string y_label;
  double y_min = 0;
  double y_max = 0;  // y_max <= y_min: fit the data
  int width = 900;
  int height = 420;
};

// A line chart with axes, ticks, a grid and a legend, drawn with OpenCV so that no plotting runtime is needed.
cv::Mat render_line_chart(const ChartSpec& spec, const std::vector<Series>& series);

}  // namespace ile::eval
