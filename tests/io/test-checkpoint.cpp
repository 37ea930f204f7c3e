#include "ile/data/hdf5.h"
#include "ile/descriptors/factory.h"
#include "ile/io/checkpoint.h"

#include "ile/data/temp_dir.h"

#include <H5Cpp.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <torch/torch.h>

#include <fstream>

namespace ile::io {
namespace {

namespace fs = std::filesystem;
using ile::TempDir;

data::Batch colour_batch(int label, int count, int seed) {
  data::Batch batch;
  cv::RNG random(seed);
  for (int i = 0; i < count; ++i) {
    data::Sample sample;
    sample.image = cv::Mat(8, 8, CV_8UC3);
    random.fill(sample.image, cv::RNG::UNIFORM, 0, 255);
    sample.label = label;
    batch.push_back(sample);
  }
  return batch;
}

// A learner with a static descriptor that has stored views, merged clusters and random-policy state.
struct Fixture {
  Fixture() : descriptor(descriptors::make_descriptor(config())), learner(*descriptor, memory_config()) {
    learner.learn(colour_batch(0, 6, 1));
    learner.learn(colour_batch(1, 5, 2));
  }
  static descriptors::DescriptorConfig config() {
    descriptors::DescriptorConfig c;
    c.kind = "hc_rgb";
    return c;
  }
  static memory::MemoryConfig memory_config() {
    memory::MemoryConfig m;
    m.cap = 3;
    m.policy = memory::Policy::random;
    m.seed = 7;
    return m;
  }
  std::unique_ptr<descriptors::Descriptor> descriptor;
  learner::Learner learner;
};

eval::RunRecord two_steps() {
  eval::RunRecord record;
  record.seconds = 1.5;
  for (int s = 1; s <= 2; ++s) {
    eval::StepRecord step;
    step.step = s;
    step.seen_samples = 6 * s;
    step.evaluation.accuracy = 0.25 * s;
    step.evaluation.total = 4;
    step.evaluation.scores.per_experience.assign(static_cast<std::size_t>(s), eval::Tally{1, 2});
    step.evaluation.scores.per_label = {{s == 2 ? 2u : 1u, 2}, {0, 2}};
    step.evaluation.scores.seen = {1, 2};
    if (s == 2) step.subsampled = eval::Evaluation{0.5, 1, 2, 0, 0, 0};
    record.steps.push_back(step);
  }
  record.confusion = eval::ConfusionMatrix(2);
  record.confusion.add(0, 1);
  record.confusion.add(1, -1);
  return record;
}

TEST(Checkpoint, RoundTripRestoresMemoryViewsRecordAndGenerators) {
  TempDir dir("ile-test-checkpoint");
  Fixture original;
  torch::manual_seed(42);
  const Checkpoint saved = capture_checkpoint(original.learner, nullptr, {{"memory", {{"cap", 3}}}}, "inc+d", {"a", "b"}, two_steps());
  const fs::path file = dir.path() / "step-000002.h5";
  write_checkpoint(file, saved);
  const double expected_draw = torch::rand({1}).item<double>();

  const Checkpoint loaded = read_checkpoint(file);
  EXPECT_EQ(loaded.config["memory"]["cap"], 3);
  EXPECT_EQ(loaded.variant, "inc+d");
  EXPECT_EQ(loaded.label_names, (std::vector<std::string>{"a", "b"}));
  ASSERT_EQ(loaded.record.steps.size(), 2u);
  EXPECT_DOUBLE_EQ(loaded.record.steps[1].evaluation.accuracy, 0.5);
  ASSERT_TRUE(loaded.record.steps[1].subsampled.has_value());
  EXPECT_DOUBLE_EQ(loaded.record.steps[1].subsampled->accuracy, 0.5);
  const eval::StepScores& scores = loaded.record.steps[1].evaluation.scores;
  ASSERT_EQ(scores.per_experience.size(), 2u);
  EXPECT_EQ(scores.per_experience[1].correct, 1u);
  EXPECT_EQ(scores.per_experience[1].total, 2u);
  EXPECT_EQ(scores.per_label[0].correct, 2u);
  EXPECT_EQ(scores.seen.total, 2u);
  EXPECT_EQ(loaded.record.confusion.counts(), two_steps().confusion.counts());

  Fixture resumed;  // a fresh learner that saw other data
  restore_checkpoint(loaded, resumed.learner, nullptr);
  const memory::MemoryState a = original.learner.memory().state();
  const memory::MemoryState b = resumed.learner.memory().state();
  EXPECT_TRUE(a.centroids == b.centroids);
  ASSERT_EQ(a.clusters.size(), b.clusters.size());
  for (std::size_t i = 0; i < a.clusters.size(); ++i) {
    EXPECT_EQ(a.clusters[i].view_id, b.clusters[i].view_id);
    EXPECT_EQ(a.clusters[i].order, b.clusters[i].order);
    EXPECT_EQ(a.clusters[i].score, b.clusters[i].score);
  }
  EXPECT_EQ(a.random_state, b.random_state);
  EXPECT_EQ(original.learner.views().ids(), resumed.learner.views().ids());
  for (std::uint64_t id : original.learner.views().ids())
    EXPECT_EQ(cv::norm(original.learner.views().at(id).image, resumed.learner.views().at(id).image, cv::NORM_INF), 0);
  EXPECT_DOUBLE_EQ(torch::rand({1}).item<double>(), expected_draw);  // the generator continues where it was

  // Both learners continue identically, the random policy included.
  original.learner.learn(colour_batch(0, 4, 3));
  resumed.learner.learn(colour_batch(0, 4, 3));
  EXPECT_EQ(original.learner.memory().state().random_state, resumed.learner.memory().state().random_state);
  EXPECT_EQ(original.learner.views().ids(), resumed.learner.views().ids());
}

TEST(Checkpoint, TruncatedCorruptForeignAndMissingFilesAreNamedErrors) {
  TempDir dir("ile-test-checkpoint");
  Fixture fixture;
  const fs::path good = dir.path() / "good.h5";
  write_checkpoint(good, capture_checkpoint(fixture.learner, nullptr, {}, "inc", {}, two_steps()));
  const auto expect_error = [](const fs::path& file, const std::string& fragment) {
    try {
      read_checkpoint(file);
      ADD_FAILURE() << file << " was accepted";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(file.string()), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  const fs::path truncated = dir.path() / "truncated.h5";
  fs::copy_file(good, truncated);
  fs::resize_file(truncated, fs::file_size(good) / 2);
  expect_error(truncated, "");

  const fs::path flipped = dir.path() / "flipped.h5";
  fs::copy_file(good, flipped);
  {
    std::fstream bytes(flipped, std::ios::in | std::ios::out | std::ios::binary);
    bytes.seekp(static_cast<std::streamoff>(fs::file_size(good) / 3));
    bytes.put('\x5a');
  }
  expect_error(flipped, "damaged: its contents do not match the SHA-256 of its seal");

  const fs::path unsealed = dir.path() / "unsealed.h5";
  { H5::H5File(unsealed.string(), H5F_ACC_TRUNC).createGroup("/something"); }
  expect_error(unsealed, "not a sealed ILE file");
  const fs::path foreign = dir.path() / "foreign.h5";
  { H5::H5File(foreign.string(), H5F_ACC_TRUNC, data::hdf5::sealed_creation()).createGroup("/something"); }
  data::hdf5::seal_file(foreign);
  expect_error(foreign, "not an ILE checkpoint");

  const fs::path text = dir.path() / "text.h5";
  std::ofstream(text) << "hello";
  expect_error(text, "not a sealed ILE file");
  expect_error(dir.path() / "absent.h5", "not found");
}

TEST(CheckpointFolder, KeepsTheNewestAndSkipsUnreadableOnes) {
  TempDir dir("ile-test-checkpoint");
  Fixture fixture;
  CheckpointFolder folder(dir.path() / "checkpoints", 2);
  eval::RunRecord record = two_steps();
  for (int steps = 1; steps <= 3; ++steps) {
    record.steps.resize(static_cast<std::size_t>(steps), record.steps.front());
    folder.save(capture_checkpoint(fixture.learner, nullptr, {}, "inc", {}, record));
  }
  EXPECT_FALSE(fs::exists(folder.dir() / "step-000001.h5"));
  EXPECT_TRUE(fs::exists(folder.dir() / "step-000002.h5"));
  fs::resize_file(folder.dir() / "step-000003.h5", 100);
  std::ofstream(folder.dir() / "step-000004.h5.tmp.123") << "partial";
  std::vector<fs::path> skipped;
  const auto found = folder.newest_valid([&](const fs::path& file, const std::string&) { skipped.push_back(file); });
  ASSERT_TRUE(found.has_value());
  EXPECT_EQ(found->first.filename(), "step-000002.h5");
  EXPECT_EQ(found->second.record.steps.size(), 2u);
  ASSERT_EQ(skipped.size(), 1u);
  EXPECT_EQ(skipped[0].filename(), "step-000003.h5");
  EXPECT_FALSE(fs::exists(folder.dir() / "step-000004.h5.tmp.123"));

  const std::vector<fs::path> left = folder.all();  // step-000002 and the unreadable step-000003
  ASSERT_EQ(left.size(), 2u);
  for (const fs::path& file : left) fs::remove(file);
  record.steps.resize(1);
  folder.save(capture_checkpoint(fixture.learner, nullptr, {}, "inc", {}, record));
  EXPECT_TRUE(fs::exists(folder.dir() / "step-000001.h5"));  // not pruned against an older run's higher steps
}

// HDF5 checksums datasets but not attributes: those are checked against their checksummed copy, so that a
// changed counter makes the checkpoint unreadable (and skipped for an older one) instead of refusing the resume.
TEST(CheckpointFolder, ATamperedAttributeIsSkippedForTheNextOlderCheckpoint) {
  TempDir dir("ile-test-checkpoint");
  Fixture fixture;
  CheckpointFolder folder(dir.path() / "checkpoints", 2);
  eval::RunRecord record = two_steps();
  for (int steps = 1; steps <= 2; ++steps) {
    record.steps.resize(static_cast<std::size_t>(steps), record.steps.front());
    folder.save(capture_checkpoint(fixture.learner, nullptr, {}, "inc", {}, record));
  }
  const fs::path newest = folder.dir() / "step-000002.h5";
  const auto set_next_id = [&](std::int64_t value) {  // sealed again, so that the check behind the seal is reached
    {
      H5::H5File file(newest.string(), H5F_ACC_RDWR);
      file.openGroup("/views").openAttribute("next_id").write(H5::PredType::NATIVE_INT64, &value);
    }
    data::hdf5::seal_file(newest);
  };
  set_next_id(7);
  try {
    read_checkpoint(newest);
    ADD_FAILURE() << "read a tampered checkpoint";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("attribute next_id of /views differs from its checksummed copy"),
              std::string::npos)
        << e.what();
  }
  std::vector<std::string> reasons;
  const auto found = folder.newest_valid([&](const fs::path&, const std::string& why) { reasons.push_back(why); });
  ASSERT_TRUE(found.has_value());
  EXPECT_EQ(found->first.filename(), "step-000001.h5");
  ASSERT_EQ(reasons.size(), 1u);
}

// Found by tests/fuzz: a damaged shape once overflowed a buffer (3-D centroids) or sized an allocation of 16 GiB.
TEST(Checkpoint, ADamagedShapeIsANamedErrorNotAnAllocation) {
  TempDir dir("ile-test-checkpoint");
  Fixture fixture;
  const fs::path file = dir.path() / "step.h5";
  const auto replace_centroids = [&](const std::vector<hsize_t>& dims, bool write) {
    write_checkpoint(file, capture_checkpoint(fixture.learner, nullptr, {}, "inc", {}, two_steps()));
    const struct Reseal {
      const fs::path& file;
      ~Reseal() { data::hdf5::seal_file(file); }  // after h5 closes: the check behind the seal is tested
    } reseal{file};
    H5::H5File h5(file.string(), H5F_ACC_RDWR);
    h5.unlink("/memory/centroids");
    H5::DSetCreatPropList properties;
    std::vector<hsize_t> chunk(dims.size(), 1);
    properties.setChunk(static_cast<int>(chunk.size()), chunk.data());
    const H5::DataSet dataset = h5.createDataSet("/memory/centroids", H5::PredType::NATIVE_FLOAT,
                                                 H5::DataSpace(static_cast<int>(dims.size()), dims.data()), properties);
    if (write) {
      std::vector<float> zeros(dims[0] * dims[1] * dims[2]);
      dataset.write(zeros.data(), H5::PredType::NATIVE_FLOAT);
    }
  };
  const auto expect_error = [&](const std::string& fragment) {
    try {
      read_checkpoint(file);
      ADD_FAILURE() << "read a damaged checkpoint";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  replace_centroids({2, 3, 4}, true);
  expect_error("/memory/centroids is not a matrix");
  replace_centroids({hsize_t{1} << 26, 64}, false);
  expect_error("/memory/centroids claims 17179869184 bytes but the file stores");
}

}  // namespace
}  // namespace ile::io
