#include "ile/memory/metric.h"

#include <gtest/gtest.h>

#include <cmath>

using ile::memory::Matrix;
using ile::memory::Metric;
using ile::memory::pairwise_distances;

namespace {

Matrix rows(std::initializer_list<std::initializer_list<float>> values) {
  Matrix m(values.size(), values.begin()->size());
  Eigen::Index i = 0;
  for (const auto& row : values) {
    Eigen::Index j = 0;
    for (float v : row) m(i, j++) = v;
    ++i;
  }
  return m;
}

}  // namespace

TEST(Metric, EuclideanMatchesHandComputedDistances) {
  const Matrix d = pairwise_distances(rows({{0, 0}, {3, 4}}), rows({{3, 4}, {0, 0}, {6, 8}}), Metric::euclidean);
  ASSERT_EQ(d.rows(), 2);
  ASSERT_EQ(d.cols(), 3);
  EXPECT_FLOAT_EQ(d(0, 0), 5);
  EXPECT_FLOAT_EQ(d(0, 1), 0);
  EXPECT_FLOAT_EQ(d(0, 2), 10);
  EXPECT_FLOAT_EQ(d(1, 0), 0);
  EXPECT_FLOAT_EQ(d(1, 2), 5);
}

TEST(Metric, CosineIsOneMinusCosineAndOneForZeroVectors) {
  const Matrix d = pairwise_distances(rows({{1, 0}, {0, 0}}), rows({{2, 0}, {0, 5}, {-1, 0}}), Metric::cosine);
  EXPECT_NEAR(d(0, 0), 0, 1e-7);
  EXPECT_NEAR(d(0, 1), 1, 1e-7);
  EXPECT_NEAR(d(0, 2), 2, 1e-7);
  EXPECT_FLOAT_EQ(d(1, 0), 1);
}

TEST(Metric, BhattacharyyaOnHistograms) {
  const Matrix d = pairwise_distances(rows({{0.5f, 0.5f}, {1, 0}}), rows({{1, 0}, {0, 1}, {2, 2}}),
                                      Metric::bhattacharyya);
  EXPECT_NEAR(d(0, 0), std::sqrt(1 - std::sqrt(0.5f)), 1e-6);  // overlap sqrt(0.5 * 1)
  EXPECT_NEAR(d(1, 1), 1, 1e-6);                                // disjoint supports
  EXPECT_NEAR(d(0, 2), 0, 1e-3);                                // same shape, other mass: scale-free
  EXPECT_NEAR(d(1, 0), 0, 1e-3);
}

TEST(Metric, BhattacharyyaRejectsNegativeValuesAndEmptyHistogramsAreFar) {
  EXPECT_THROW(pairwise_distances(rows({{-1, 1}}), rows({{1, 0}}), Metric::bhattacharyya), std::invalid_argument);
  const Matrix d = pairwise_distances(rows({{0, 0}}), rows({{1, 0}}), Metric::bhattacharyya);
  EXPECT_FLOAT_EQ(d(0, 0), 1);
}

TEST(Metric, DimensionMismatchIsAnError) {
  EXPECT_THROW(pairwise_distances(rows({{1, 2}}), rows({{1, 2, 3}}), Metric::euclidean), std::invalid_argument);
}

TEST(Metric, NamesRoundTripAndUnknownNamesListTheValidOnes) {
  for (const auto& name : ile::memory::metric_names())
    EXPECT_EQ(ile::memory::metric_name(ile::memory::parse_metric(name)), name);
  try {
    ile::memory::parse_metric("manhattan");
    FAIL() << "expected an error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("euclidean, cosine, bhattacharyya"), std::string::npos);
  }
}
