#include "ile/memory/cluster_memory.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <random>
#include <set>

using namespace ile::memory;

namespace {

Eigen::RowVectorXf point(std::initializer_list<float> values) {
  Eigen::RowVectorXf p(values.size());
  Eigen::Index i = 0;
  for (float v : values) p(i++) = v;
  return p;
}

MemoryConfig config(std::size_t cap, Policy policy, int k = 5) {
  MemoryConfig c;
  c.cap = cap;
  c.policy = policy;
  c.k = k;
  return c;
}

// Cluster of `label` whose centroid is the 1-D value x; fails the test when absent.
const Cluster& cluster_at(const ClusterMemory& memory, int label, float x) {
  for (std::size_t i = 0; i < memory.size(); ++i)
    if (memory.clusters()[i].label == label && memory.centroids()(i, 0) == x) return memory.clusters()[i];
  ADD_FAILURE() << "no cluster of label " << label << " at " << x;
  static const Cluster none{-1, 0, 0, 0};
  return none;
}

std::vector<float> positions(const ClusterMemory& memory, int label) {
  std::vector<float> xs;
  for (std::size_t i = 0; i < memory.size(); ++i)
    if (memory.clusters()[i].label == label) xs.push_back(memory.centroids()(i, 0));
  std::sort(xs.begin(), xs.end());
  return xs;
}

}  // namespace

TEST(ClusterMemory, UnlimitedMemoryKeepsEveryViewAndAddsLabelsOnTheFly) {
  ClusterMemory memory(config(0, Policy::closest));
  for (int i = 0; i < 50; ++i) EXPECT_TRUE(memory.insert(point({float(i), 0}), i % 7 * 1000, i).empty());
  EXPECT_EQ(memory.size(), 50u);
  EXPECT_EQ(memory.labels(), (std::vector<int>{0, 1000, 2000, 3000, 4000, 5000, 6000}));
  EXPECT_EQ(memory.clusters_of(0), 8u);
  EXPECT_EQ(memory.dimension(), 2u);
  for (const Cluster& c : memory.clusters()) EXPECT_EQ(c.score, 0);
}

TEST(ClusterMemory, ClosestMergesTheClosestPairKeepingTheEarlierOnEqualScores) {
  ClusterMemory memory(config(2, Policy::closest));
  memory.insert(point({0}), 0, 100);
  memory.insert(point({10}), 0, 101);
  EXPECT_EQ(memory.insert(point({1}), 0, 102), std::vector<std::uint64_t>{102});
  EXPECT_EQ(positions(memory, 0), (std::vector<float>{0, 10}));
  EXPECT_EQ(cluster_at(memory, 0, 0).score, 1);
  EXPECT_EQ(cluster_at(memory, 0, 10).score, 0);

  // 10 and 11 tie on score 0: 10 was inserted earlier and stays.
  EXPECT_EQ(memory.insert(point({11}), 0, 103), std::vector<std::uint64_t>{103});
  EXPECT_EQ(cluster_at(memory, 0, 10).score, 1);
}

TEST(ClusterMemory, ClosestKeepsTheHigherScoreEvenWhenItIsTheLaterCluster) {
  ClusterMemory memory(config(2, Policy::closest));
  memory.insert(point({0}), 0, 1);     // A
  memory.insert(point({10}), 0, 2);    // B
  memory.insert(point({10.5}), 0, 3);  // merges into B: B score 1
  ASSERT_EQ(cluster_at(memory, 0, 10).score, 1);
  // {A, B, 100}: the closest pair is A-B and B's higher score wins although A is older.
  EXPECT_EQ(memory.insert(point({100}), 0, 4), std::vector<std::uint64_t>{1});
  EXPECT_EQ(positions(memory, 0), (std::vector<float>{10, 100}));
  EXPECT_EQ(cluster_at(memory, 0, 10).score, 2);
}

TEST(ClusterMemory, CapIsPerLabel) {
  ClusterMemory memory(config(2, Policy::closest));
  for (int i = 0; i < 4; ++i) memory.insert(point({float(i)}), 0, i);
  for (int i = 0; i < 2; ++i) memory.insert(point({float(i)}), 1, 10 + i);
  EXPECT_EQ(memory.clusters_of(0), 2u);
  EXPECT_EQ(memory.clusters_of(1), 2u);
}

TEST(ClusterMemory, CombinationFollowsAlgorithmOne) {
  MemoryConfig c = config(2, Policy::combination);
  c.n_updates = 3;
  ClusterMemory memory(c);
  memory.insert(point({0}), 0, 0);   // A
  memory.insert(point({10}), 0, 1);  // B

  // j = 1: farthest pair A-B penalises A; closest A-C merges into A (+1): A gets both.
  EXPECT_EQ(memory.insert(point({1}), 0, 2), std::vector<std::uint64_t>{2});
  EXPECT_EQ(cluster_at(memory, 0, 0).score, 0);
  EXPECT_EQ(cluster_at(memory, 0, 10).score, 0);

  // j = 2: farthest A-D penalises A; closest B-D merges into B.
  EXPECT_EQ(memory.insert(point({11}), 0, 3), std::vector<std::uint64_t>{3});
  EXPECT_EQ(cluster_at(memory, 0, 0).score, -1);
  EXPECT_EQ(cluster_at(memory, 0, 10).score, 1);

  // j = 3, a multiple of n_updates: the worst-scored cluster (A) is removed.
  EXPECT_EQ(memory.insert(point({5}), 0, 4), std::vector<std::uint64_t>{0});
  EXPECT_EQ(positions(memory, 0), (std::vector<float>{5, 10}));

  // j = 4: farthest pair E(5)-F(20) would penalise E, but the merge B-E drops E: nobody is penalised.
  EXPECT_EQ(memory.insert(point({20}), 0, 5), std::vector<std::uint64_t>{4});
  EXPECT_EQ(cluster_at(memory, 0, 10).score, 2);
  EXPECT_EQ(cluster_at(memory, 0, 20).score, 0);

  // j = 5: B-F and F-G tie at 10: the first pair in insertion order (B-F) merges; B is also the farthest.
  EXPECT_EQ(memory.insert(point({30}), 0, 6), std::vector<std::uint64_t>{5});
  EXPECT_EQ(cluster_at(memory, 0, 10).score, 2);

  // j = 6: G and H tie on the worst score 0: the earlier (G) is removed.
  EXPECT_EQ(memory.insert(point({40}), 0, 7), std::vector<std::uint64_t>{6});
  EXPECT_EQ(positions(memory, 0), (std::vector<float>{10, 40}));
  EXPECT_EQ(memory.full_inserts(), 6u);
  memory.check_invariants();
}

TEST(ClusterMemory, CombinationCountsFullInsertsOverAllLabels) {
  MemoryConfig c = config(2, Policy::combination);
  c.n_updates = 2;
  ClusterMemory memory(c);
  memory.insert(point({0}), 0, 0);
  memory.insert(point({10}), 0, 1);
  memory.insert(point({0}), 1, 10);
  memory.insert(point({100}), 1, 11);
  EXPECT_EQ(memory.insert(point({1}), 0, 2), std::vector<std::uint64_t>{2});  // j = 1: merge
  // j = 2 happens in label 1: a removal of the worst (all 0: the earliest), not a merge of 0 and 1.
  EXPECT_EQ(memory.insert(point({1}), 1, 12), std::vector<std::uint64_t>{10});
  EXPECT_EQ(positions(memory, 1), (std::vector<float>{1, 100}));
}

TEST(ClusterMemory, RandomDropsAUniformSeededChoice) {
  std::map<std::uint64_t, int> dropped_counts;
  for (std::uint64_t seed = 0; seed < 300; ++seed) {
    MemoryConfig c = config(2, Policy::random);
    c.seed = seed;
    ClusterMemory memory(c), twin(c);
    std::vector<std::uint64_t> dropped, twin_dropped;
    for (int i = 0; i < 3; ++i) {
      dropped = memory.insert(point({float(i)}), 0, i);
      twin_dropped = twin.insert(point({float(i)}), 0, i);
    }
    ASSERT_EQ(dropped.size(), 1u);
    EXPECT_EQ(dropped, twin_dropped);
    EXPECT_EQ(memory.clusters_of(0), 2u);
    ++dropped_counts[dropped[0]];
  }
  ASSERT_EQ(dropped_counts.size(), 3u);
  for (const auto& [view, count] : dropped_counts) EXPECT_GT(count, 60) << "view " << view;
}

TEST(ClusterMemory, PredictTakesTheModeOfTheKNearest) {
  ClusterMemory memory(config(0, Policy::closest, 3));
  memory.insert(point({0}), 0, 0);
  memory.insert(point({1}), 0, 1);
  memory.insert(point({0.5}), 1, 2);
  const auto predictions = memory.predict(point({0.375}));
  ASSERT_EQ(predictions.size(), 1u);
  EXPECT_EQ(predictions[0].label, 0);
  EXPECT_FLOAT_EQ(predictions[0].confidence, 2.0f / 3.0f);
  EXPECT_NEAR(predictions[0].distance, 0.125, 1e-6);
}

TEST(ClusterMemory, ATieBetweenLabelsGoesToTheLabelOwningTheNearest) {
  ClusterMemory memory(config(0, Policy::closest, 4));
  memory.insert(point({0}), 0, 0);
  memory.insert(point({3}), 0, 1);
  memory.insert(point({1}), 1, 2);
  memory.insert(point({2}), 1, 3);
  Matrix queries(2, 1);
  queries << 1.25f, -0.25f;  // 2 votes each; nearest is label 1, then label 0
  const auto predictions = memory.predict(queries);
  EXPECT_EQ(predictions[0].label, 1);
  EXPECT_EQ(predictions[1].label, 0);
  EXPECT_FLOAT_EQ(predictions[0].confidence, 0.5f);
}

TEST(ClusterMemory, VotesListEveryLabelAmongTheKNearestMostVotedFirstTiesByTheNearest) {
  ClusterMemory memory(config(0, Policy::closest, 5));
  memory.insert(point({0}), 2, 0);
  memory.insert(point({1}), 0, 1);
  memory.insert(point({2}), 1, 2);
  memory.insert(point({3}), 0, 3);
  memory.insert(point({4}), 1, 4);
  memory.insert(point({50}), 3, 5);  // not among the 5 nearest: no vote
  const auto votes = memory.predict(point({0.9}))[0].votes;
  // Labels 0 and 1 have 2 votes each, 0's nearest is nearer; label 2 has 1.
  ASSERT_EQ(votes.size(), 3u);
  EXPECT_EQ(votes[0].label, 0);
  EXPECT_FLOAT_EQ(votes[0].share, 0.4f);
  EXPECT_EQ(votes[1].label, 1);
  EXPECT_FLOAT_EQ(votes[1].share, 0.4f);
  EXPECT_EQ(votes[2].label, 2);
  EXPECT_FLOAT_EQ(votes[2].share, 0.2f);
  EXPECT_EQ(memory.predict(point({0.9}))[0].label, votes[0].label);
}

TEST(ClusterMemory, EqualDistancesRankTheEarlierInsertedFirst) {
  ClusterMemory memory(config(0, Policy::closest, 1));
  memory.insert(point({1, 0}), 7, 0);
  memory.insert(point({-1, 0}), 3, 1);
  EXPECT_EQ(memory.predict(point({0, 0}))[0].label, 7);
}

TEST(ClusterMemory, KLargerThanTheMemoryUsesEveryCentroid) {
  ClusterMemory memory(config(0, Policy::closest, 5));
  memory.insert(point({0}), 4, 0);
  memory.insert(point({1}), 4, 1);
  const auto prediction = memory.predict(point({5}))[0];
  EXPECT_EQ(prediction.label, 4);
  EXPECT_FLOAT_EQ(prediction.confidence, 1.0f);
}

TEST(ClusterMemory, FarQueriesAreUnknownAndAnEmptyMemoryKnowsNothing) {
  MemoryConfig c = config(0, Policy::closest, 1);
  c.unknown_distance = 2.0f;
  ClusterMemory memory(c);
  EXPECT_TRUE(memory.predict(point({0}))[0].unknown());
  memory.insert(point({0}), 1, 0);
  Matrix queries(2, 1);
  queries << 1.5f, 2.5f;
  const auto predictions = memory.predict(queries);
  EXPECT_EQ(predictions[0].label, 1);
  EXPECT_TRUE(predictions[1].unknown());
  EXPECT_FLOAT_EQ(predictions[1].distance, 2.5f);
}

TEST(ClusterMemory, BatchedPredictionEqualsAPerQueryBruteForce) {
  std::mt19937 random(7);
  std::normal_distribution<float> normal;
  for (Metric metric : {Metric::euclidean, Metric::cosine}) {
    MemoryConfig c = config(0, Policy::closest, 5);
    c.metric = metric;
    ClusterMemory memory(c);
    Matrix centroids(300, 8);
    for (Eigen::Index i = 0; i < centroids.rows(); ++i) {
      for (Eigen::Index j = 0; j < centroids.cols(); ++j) centroids(i, j) = normal(random);
      memory.insert(centroids.row(i), int(i % 6), i);
    }
    Matrix queries(5000, 8);  // more than one query block
    for (Eigen::Index i = 0; i < queries.size(); ++i) queries.data()[i] = normal(random);
    const auto predictions = memory.predict(queries);
    for (Eigen::Index q = 0; q < queries.rows(); q += 97) {
      const Matrix d = pairwise_distances(queries.row(q), centroids, metric);
      std::vector<int> order(centroids.rows());
      std::iota(order.begin(), order.end(), 0);
      std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return d(0, a) < d(0, b); });
      std::map<int, int> votes;
      for (int r = 0; r < 5; ++r) ++votes[order[r] % 6];
      int best = -1;
      for (int r = 4; r >= 0; --r)  // walking back from the 5th lets the nearest win ties
        if (best < 0 || votes[order[r] % 6] >= votes[best]) best = order[r] % 6;
      EXPECT_EQ(predictions[q].label, best) << "query " << q;
      EXPECT_NEAR(predictions[q].distance, d(0, order[0]), 1e-5);  // GEMM vs GEMV rounding
    }
  }
}

TEST(ClusterMemory, SetCentroidsReplacesEveryRowAndMayChangeTheDimension) {
  ClusterMemory memory(config(0, Policy::closest, 1));
  memory.insert(point({0}), 0, 0);
  memory.insert(point({10}), 1, 1);
  Matrix moved(2, 2);
  moved << 10, 10, 0, 0;
  memory.set_centroids(moved);
  EXPECT_EQ(memory.dimension(), 2u);
  EXPECT_EQ(memory.predict(point({1, 1}))[0].label, 1);
  memory.insert(point({5, 5}), 2, 2);
  EXPECT_EQ(memory.size(), 3u);
  EXPECT_THROW(memory.set_centroids(Matrix(1, 2)), std::invalid_argument);
}

TEST(ClusterMemory, InvalidInputIsRejected) {
  EXPECT_THROW(ClusterMemory(config(0, Policy::closest, 0)), std::invalid_argument);
  EXPECT_THROW(ClusterMemory(config(1, Policy::closest)), std::invalid_argument);
  ClusterMemory memory(config(0, Policy::closest));
  memory.insert(point({0, 1}), 0, 0);
  EXPECT_THROW(memory.insert(point({0}), 0, 1), std::invalid_argument);
  EXPECT_THROW(memory.insert(point({NAN, 0}), 0, 1), std::invalid_argument);
  EXPECT_THROW(parse_policy("fifo"), std::invalid_argument);
}

TEST(ClusterMemory, InvariantsHoldAfterEveryInsertForEveryPolicy) {
  for (Policy policy : {Policy::closest, Policy::combination, Policy::random}) {
    for (Metric metric : {Metric::euclidean, Metric::cosine, Metric::bhattacharyya}) {
      MemoryConfig c = config(7, policy);
      c.metric = metric;
      c.seed = 3;
      ClusterMemory memory(c);
      std::mt19937 random(11);
      std::uniform_real_distribution<float> uniform(0.0f, 1.0f);
      std::set<std::uint64_t> live;
      for (std::uint64_t view = 0; view < 600; ++view) {
        Eigen::RowVectorXf p(4);
        for (int j = 0; j < 4; ++j) p(j) = uniform(random);
        live.insert(view);
        for (std::uint64_t dropped : memory.insert(p, int(random() % 5), view)) {
          ASSERT_EQ(live.erase(dropped), 1u) << "dropped a view that was not live";
        }
        memory.check_invariants();
      }
      std::set<std::uint64_t> referenced;
      for (const Cluster& cluster : memory.clusters()) referenced.insert(cluster.view_id);
      EXPECT_EQ(referenced, live) << policy_name(policy) << " " << metric_name(metric);
      EXPECT_EQ(memory.size(), 35u);
    }
  }
}

TEST(ClusterMemory, AddingABatchIsInsertingEachRowInTurn) {
  ClusterMemory one_by_one(config(2, Policy::closest)), batched(config(2, Policy::closest));
  ile::memory::Matrix rows(5, 1);
  rows << 0, 1, 5, 2, 9;
  const std::vector<int> labels = {0, 0, 0, 1, 0};
  const std::vector<std::uint64_t> views = {10, 11, 12, 13, 14};
  std::vector<std::uint64_t> dropped;
  for (int i = 0; i < 5; ++i)
    for (std::uint64_t view : one_by_one.insert(rows.row(i), labels[i], views[i])) dropped.push_back(view);
  ile::memory::Classifier& classifier = batched;
  EXPECT_EQ(classifier.add(rows, labels, views), dropped);
  EXPECT_EQ(batched.state().centroids, one_by_one.state().centroids);
  EXPECT_THROW(classifier.add(rows, {0, 1}, views), std::invalid_argument);
}
