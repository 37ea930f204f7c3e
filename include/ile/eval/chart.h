#pragma once
#include <opencv2/core/mat.hpp>

#include <optional>
#include <string>
#include <vector>

namespace ile::eval {

struct Series {
  std::string name;
  std::vector<double> x;
  std::vector<double> y;
  std::vector<double> band;  // if not empty, a shaded band y ± band (e.g. one std over seeds)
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

// A bar per name (e.g. per-class accuracy), y from spec.y_min to spec.y_max (or fitted), names below the bars.
cv::Mat render_bar_chart(const ChartSpec& spec, const std::vector<std::string>& names,
                         const std::vector<double>& values);

struct HeatmapSpec {
  std::string title;
  std::string row_label;
  std::string column_label;
  std::vector<std::string> rows;  // one name per row, drawn at the left (every n-th when the cells are small)
  std::vector<std::string> columns;
};

// A grid of cells coloured by value in [0, 1] (viridis; an empty cell is left white), with each cell's `text`
// written in it when the cells are large enough. `values` is rows x columns; `text`, if not empty, too.
cv::Mat render_heatmap(const HeatmapSpec& spec, const std::vector<std::vector<std::optional<double>>>& values,
                       const std::vector<std::vector<std::string>>& text = {});

}  // namespace ile::eval
