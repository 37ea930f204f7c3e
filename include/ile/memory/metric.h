#pragma once
#include <Eigen/Core>

#include <string>
#include <vector>

namespace ile::memory {

// Row-major: one vector per row, as descriptors arrive.
using Matrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MatrixRef = Eigen::Ref<const Matrix>;

enum class Metric {
  euclidean,      // ||a - b||
  cosine,         // 1 - cos(a, b); 1 for a zero vector
  bhattacharyya,  // sqrt(1 - sum sqrt(a_i b_i) / sqrt(sum a * sum b)) for non-negative histograms; 1 if empty
};

Metric parse_metric(const std::string& name);  // throws std::invalid_argument listing the valid names
std::string metric_name(Metric metric);
const std::vector<std::string>& metric_names();

// Every metric is d(q, c) = finish(term_q, key), key = offset_c + scale_c * <t(q), t(c)>, with t the identity
// (sqrt for bhattacharyya) and finish increasing in the key. So one GEMM of transformed rows gives keys that
// rank centroids for each query, and only the winners need `finish`.
struct PreparedRows {
  Matrix transformed;      // t(rows); empty when t is the identity
  Eigen::VectorXf offset;  // per row, used when the rows are the centroids
  Eigen::VectorXf scale;
  Eigen::VectorXf term;    // per row, used when the rows are the queries
};

PreparedRows prepare_rows(const MatrixRef& rows, Metric metric);
// t(rows): `prepared.transformed` or the rows themselves.
MatrixRef transformed_rows(const MatrixRef& rows, const PreparedRows& prepared);
float finish_distance(Metric metric, float query_term, float key);

// Distances between every row of `a` (n x d) and every row of `b` (m x d) as an n x m matrix.
Matrix pairwise_distances(const MatrixRef& a, const MatrixRef& b, Metric metric);

}  // namespace ile::memory
