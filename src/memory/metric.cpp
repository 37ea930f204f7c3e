#include "ile/memory/metric.h"

#include <cmath>
#include <stdexcept>

namespace ile::memory {

const std::vector<std::string>& metric_names() {
  static const std::vector<std::string> names = {"euclidean", "cosine", "bhattacharyya"};
  return names;
}

Metric parse_metric(const std::string& name) {
  if (name == "euclidean") return Metric::euclidean;
  if (name == "cosine") return Metric::cosine;
  if (name == "bhattacharyya") return Metric::bhattacharyya;
  throw std::invalid_argument("unknown metric '" + name + "' (valid: euclidean, cosine, bhattacharyya)");
}

std::string metric_name(Metric metric) { return metric_names().at(static_cast<std::size_t>(metric)); }

PreparedRows prepare_rows(const MatrixRef& rows, Metric metric) {
  PreparedRows prepared;
  const Eigen::Index n = rows.rows();
  switch (metric) {
    case Metric::euclidean:  // ||q-c||^2 = ||q||^2 + (||c||^2 - 2 q.c)
      prepared.term = rows.rowwise().squaredNorm();
      prepared.offset = prepared.term;
      prepared.scale = Eigen::VectorXf::Constant(n, -2.0f);
      break;
    case Metric::cosine: {  // 1 - q.c / (|q| |c|) = 1 + (-q.c / |c|) / |q|
      prepared.term = rows.rowwise().norm();
      prepared.offset = Eigen::VectorXf::Zero(n);
      prepared.scale = (prepared.term.array() > 0).select(-prepared.term.array().inverse(), 0.0f);
      break;
    }
    case Metric::bhattacharyya: {  // sqrt(1 + (-sqrt(q).sqrt(c) / sqrt(mass c)) / sqrt(mass q))
      if ((rows.array() < 0.0f).any())
        throw std::invalid_argument("bhattacharyya distance needs non-negative histograms");
      prepared.transformed = rows.cwiseSqrt();
      prepared.term = rows.rowwise().sum().cwiseSqrt();
      prepared.offset = Eigen::VectorXf::Zero(n);
      prepared.scale = (prepared.term.array() > 0).select(-prepared.term.array().inverse(), 0.0f);
      break;
    }
  }
  return prepared;
}

MatrixRef transformed_rows(const MatrixRef& rows, const PreparedRows& prepared) {
  return prepared.transformed.size() > 0 ? MatrixRef(prepared.transformed) : rows;
}

float finish_distance(Metric metric, float query_term, float key) {
  switch (metric) {
    case Metric::euclidean: return std::sqrt(std::max(0.0f, query_term + key));
    case Metric::cosine: return query_term > 0 ? 1.0f + key / query_term : 1.0f;
    case Metric::bhattacharyya: return query_term > 0 ? std::sqrt(std::max(0.0f, 1.0f + key / query_term)) : 1.0f;
  }
  throw std::logic_error("unhandled metric");
}

Matrix pairwise_distances(const MatrixRef& a, const MatrixRef& b, Metric metric) {
  if (a.cols() != b.cols())
    throw std::invalid_argument("pairwise_distances: dimensions differ (" + std::to_string(a.cols()) + " vs " +
                                std::to_string(b.cols()) + ")");
  const PreparedRows pa = prepare_rows(a, metric), pb = prepare_rows(b, metric);
  Matrix distances = transformed_rows(a, pa) * transformed_rows(b, pb).transpose();
  for (Eigen::Index i = 0; i < distances.rows(); ++i)
    for (Eigen::Index j = 0; j < distances.cols(); ++j)
      distances(i, j) = finish_distance(metric, pa.term(i), pb.offset(j) + pb.scale(j) * distances(i, j));
  return distances;
}

}  // namespace ile::memory
