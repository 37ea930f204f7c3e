#include "ile/eval/evaluator.h"
#include "ile/learner/learner.h"

#include <gtest/gtest.h>

#include <opencv2/core.hpp>

#include <optional>
#include <string>
#include <vector>

using namespace ile;

namespace {

// Describes an image by its mean intensity times a gain; an update changes the gain, as a finetune would.
class MeanDescriptor : public descriptors::Descriptor {
 public:
  std::string name() const override { return "mean"; }
  descriptors::Matrix describe(const std::vector<cv::Mat>& images) override {
    ++calls;
    described += images.size();
    descriptors::Matrix rows(static_cast<Eigen::Index>(images.size()), 1);
    for (std::size_t i = 0; i < images.size(); ++i) rows(i, 0) = gain * static_cast<float>(cv::mean(images[i])[0]);
    return rows;
  }
  int version() const override { return version_; }
  void set_gain(float g) {
    gain = g;
    ++version_;
  }
  float gain = 1;
  int calls = 0;
  std::size_t described = 0;

 private:
  int version_ = 0;
};

class RecordingUpdater : public train::EncoderUpdater {
 public:
  explicit RecordingUpdater(MeanDescriptor& descriptor) : descriptor_(descriptor) {}
  bool update(const std::vector<cv::Mat>& views, const std::vector<int>& labels) override {
    seen_views = views.size();
    seen_labels = labels;
    descriptor_.set_gain(descriptor_.gain * 2);
    return true;
  }
  std::size_t seen_views = 0;
  std::vector<int> seen_labels;

 private:
  MeanDescriptor& descriptor_;
};

data::Sample sample(int value, int label) {
  data::Sample s;
  s.image = cv::Mat(4, 4, CV_8UC1, cv::Scalar(value));
  s.label = label;
  s.origin = "test #" + std::to_string(value);
  return s;
}

memory::MemoryConfig capped(std::size_t cap) {
  memory::MemoryConfig config;
  config.cap = cap;
  config.k = 1;
  return config;
}

}  // namespace

TEST(Learner, KeepsExactlyTheViewsTheMemoryReferences) {
  MeanDescriptor descriptor;
  learner::Learner learner(descriptor, capped(2));
  learner.learn({sample(10, 0), sample(11, 0), sample(50, 0), sample(90, 1)});
  EXPECT_EQ(learner.memory().size(), 3u);
  EXPECT_EQ(learner.views().size(), 3u);
  for (const memory::Cluster& cluster : learner.memory().clusters()) EXPECT_TRUE(learner.views().contains(cluster.view_id));
  // 3 views of 16 bytes plus 3 one-float centroids.
  EXPECT_EQ(learner.stored_bytes(), 3u * 16u + 3u * sizeof(float));
}

TEST(Learner, StoredViewsAreCopiesOfTheInput) {
  MeanDescriptor descriptor;
  learner::Learner learner(descriptor, capped(0));
  data::Batch batch = {sample(10, 0)};
  learner.learn(batch);
  batch[0].image.setTo(99);
  const auto& cluster = learner.memory().clusters().front();
  EXPECT_EQ(learner.views().at(cluster.view_id).image.at<uchar>(0, 0), 10);
}

TEST(Learner, AnUpdateSeesEveryStoredViewAndReembedsEveryCentroid) {
  MeanDescriptor descriptor;
  RecordingUpdater updater(descriptor);
  learner::Learner learner(descriptor, capped(2), &updater);
  learner.learn({sample(10, 0), sample(20, 1), sample(30, 1), sample(200, 1)});
  EXPECT_EQ(updater.seen_views, 3u);
  std::vector<int> labels = updater.seen_labels;
  std::sort(labels.begin(), labels.end());
  EXPECT_EQ(labels, (std::vector<int>{0, 1, 1}));
  for (std::size_t i = 0; i < learner.memory().size(); ++i) {
    const auto& view = learner.views().at(learner.memory().clusters()[i].view_id);
    EXPECT_FLOAT_EQ(learner.memory().centroids()(i, 0), 2.0f * static_cast<float>(view.image.at<uchar>(0, 0)));
  }
}

TEST(Evaluator, DescribesTheTestSetAgainOnlyWhenTheDescriptorChanged) {
  MeanDescriptor descriptor;
  learner::Learner learner(descriptor, capped(0));
  learner.learn({sample(10, 0), sample(200, 1)});
  const data::Batch test = {sample(12, 0), sample(190, 1), sample(120, 0)};
  eval::Evaluator evaluator(test, {0, 0});
  const std::size_t before = descriptor.described;
  const eval::Evaluation first = evaluator.evaluate(learner, 1);
  EXPECT_EQ(descriptor.described, before + 3);
  EXPECT_EQ(first.correct, 2u);
  EXPECT_NEAR(first.accuracy, 2.0 / 3.0, 1e-12);
  evaluator.evaluate(learner, 1);
  EXPECT_EQ(descriptor.described, before + 3);
  descriptor.set_gain(1.0f);
  evaluator.evaluate(learner, 1);
  EXPECT_EQ(descriptor.described, before + 6);
}

TEST(RunStream, RecordsOneStepPerBatchWithCumulativeCounts) {
  MeanDescriptor descriptor;
  learner::Learner learner(descriptor, capped(1 + 1));
  data::Stream stream;
  stream.train_batches = {{sample(10, 0), sample(12, 0), sample(14, 0)}, {sample(200, 1), sample(202, 1)}};
  stream.test = {sample(11, 0), sample(201, 1)};
  std::vector<int> reported;
  const eval::RunRecord record =
      eval::run_stream(stream, learner, [&](const eval::StepRecord& step, const eval::RunRecord&) { reported.push_back(step.step); });
  ASSERT_EQ(record.steps.size(), 2u);
  EXPECT_EQ(reported, (std::vector<int>{1, 2}));
  EXPECT_EQ(record.steps[0].seen_samples, 3u);
  EXPECT_EQ(record.steps[0].seen_labels, 1u);
  EXPECT_EQ(record.steps[0].clusters, 2u);
  EXPECT_DOUBLE_EQ(record.steps[0].evaluation.accuracy, 0.5);
  EXPECT_EQ(record.steps[1].seen_samples, 5u);
  EXPECT_EQ(record.steps[1].seen_labels, 2u);
  EXPECT_EQ(record.steps[1].clusters, 4u);
  EXPECT_DOUBLE_EQ(record.steps[1].evaluation.accuracy, 1.0);
}

TEST(RunStream, ScoresEveryExperienceAndTheLastConfusionFromTheSamePredictions) {
  MeanDescriptor descriptor;
  learner::Learner learner(descriptor, capped(0));
  data::Stream stream;
  // Label 2 arrives at step 3 exactly on label 0's test view, which it then takes over: label 0 is forgotten.
  stream.train_batches = {{sample(10, 0)}, {sample(200, 1)}, {sample(11, 2)}};
  stream.test = {sample(11, 0), sample(201, 1), sample(13, 2)};
  const eval::RunRecord record = eval::run_stream(stream, learner);
  const eval::AccuracyMatrix R = eval::accuracy_matrix(record);
  using Row = std::vector<std::optional<double>>;
  ASSERT_EQ(R.size(), 3u);
  EXPECT_EQ(R[0], (Row{1.0}));
  EXPECT_EQ(R[1], (Row{1.0, 1.0}));
  EXPECT_EQ(R[2], (Row{0.0, 1.0, 1.0}));
  const eval::ContinualSummary summary = eval::summarize(R);
  EXPECT_DOUBLE_EQ(summary.average_accuracy.value(), 2.0 / 3.0);
  EXPECT_DOUBLE_EQ(summary.forgetting.value(), 0.5);
  EXPECT_DOUBLE_EQ(summary.bwt.value(), -0.5);
  EXPECT_EQ(record.confusion.count(0, 2), 1u);
  EXPECT_EQ(record.confusion.count(1, 1), 1u);
  EXPECT_EQ(record.confusion.count(2, 2), 1u);
  EXPECT_EQ(record.label_names, (std::vector<std::string>{"label 0", "label 1", "label 2"}));
  // After step 1 only label 0's test view counts as seen; label 1's is scored per label only.
  EXPECT_EQ(record.steps[0].evaluation.scores.seen.total, 1u);
  EXPECT_EQ(record.steps[0].evaluation.scores.per_label[1].total, 1u);
  EXPECT_EQ(record.steps[0].evaluation.scores.per_label[1].correct, 0u);
}

namespace {

// A classifier that remembers what it was given and keeps the views of label 1 only.
class LabelOneClassifier : public memory::Classifier {
 public:
  std::vector<std::uint64_t> add(const memory::MatrixRef& descriptors, const std::vector<int>& labels,
                                 const std::vector<std::uint64_t>& view_ids) override {
    rows += static_cast<std::size_t>(descriptors.rows());
    std::vector<std::uint64_t> dropped;
    for (std::size_t i = 0; i < labels.size(); ++i)
      if (labels[i] != 1) dropped.push_back(view_ids[i]);
    return dropped;
  }
  std::vector<memory::Prediction> predict(const memory::MatrixRef& queries) const override {
    return std::vector<memory::Prediction>(static_cast<std::size_t>(queries.rows()), {1, 1.0f, 0.0f});
  }
  std::size_t rows = 0;
};

}  // namespace

TEST(Learner, DrivesAnyClassifierAndKeepsOnlyTheViewsItRefersTo) {
  MeanDescriptor descriptor;
  LabelOneClassifier classifier;
  learner::Learner learner(descriptor, classifier);
  learner.learn({sample(10, 0), sample(20, 1), sample(30, 1)});
  EXPECT_EQ(classifier.rows, 3u);
  EXPECT_EQ(learner.views().size(), 2u);  // the two of label 1
  EXPECT_EQ(learner.memory().size(), 0u);  // the cluster memory is not the classifier
  const std::vector<memory::Prediction> predictions = learner.predict(descriptors::Matrix::Zero(4, 1));
  ASSERT_EQ(predictions.size(), 4u);
  EXPECT_EQ(predictions[0].label, 1);
}
