#include "ile/dist/world.h"
#include "ile/encoders/preprocess.h"
#include "ile/eval/evaluator.h"
#include "ile/train/finetuner.h"
#include "ile/train/softmax_regression.h"
#include "numeric.h"

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <torch/torch.h>

#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <future>
#include <map>
#include <numeric>

using namespace ile;

namespace {

descriptors::EncoderConfig small_encoder() {
  descriptors::EncoderConfig config;
  config.input_size = 32;
  config.seed = 3;
  return config;
}

std::vector<cv::Mat> views(int count) {
  cv::RNG random(11);
  std::vector<cv::Mat> images;
  for (int i = 0; i < count; ++i) {
    cv::Mat image(32, 32, CV_8UC3);
    random.fill(image, cv::RNG::UNIFORM, 0, 255);
    images.push_back(image);
  }
  return images;
}

std::map<std::string, at::Tensor> snapshot(torch::nn::Module& module) {
  std::map<std::string, at::Tensor> tensors;
  for (const auto& item : module.named_parameters()) tensors[item.key()] = item.value().detach().clone();
  for (const auto& item : module.named_buffers()) tensors[item.key()] = item.value().detach().clone();
  return tensors;
}

// A fresh network's BatchNorm statistics are (0, 1), under which its eval-mode features nearly vanish and the
// head would get no gradient worth the name: forward passes in train mode give them the data's statistics.
void calibrate(encoders::EncoderImpl& encoder, const at::Tensor& inputs) {
  torch::NoGradGuard no_grad;
  encoder.train();
  for (int i = 0; i < 30; ++i) encoder.forward(inputs);
  encoder.eval();
}

bool is_head(const std::string& name) { return name.rfind("classifier.1.", 0) == 0; }

class Finetuner : public ::testing::Test {
 protected:
  void SetUp() override { torch::manual_seed(0); }
  std::vector<cv::Mat> images = views(10);
  std::vector<int> labels = {0, 1, 2, 0, 1, 2, 0, 1, 2, 0};
  at::Tensor targets = torch::tensor(std::vector<int64_t>(labels.begin(), labels.end()));
};

}  // namespace

TEST_F(Finetuner, PhaseOneOnCachedFeaturesEqualsTheNaiveLoop) {
  train::FinetuneConfig config;
  config.head_epochs = 5;
  config.batch_size = 4;
  descriptors::EncoderDescriptor cached(
      "mobilenet_v2", small_encoder()), naive("mobilenet_v2", small_encoder());
  cached.encoder().set_num_classes(3);
  naive.encoder().set_num_classes(3);
  const at::Tensor inputs = encoders::to_input_batch(images, 32);
  calibrate(cached.encoder(), inputs);
  calibrate(naive.encoder(), inputs);

  torch::manual_seed(7);
  train::TwoPhaseFinetuner(cached, config).train_head(inputs, targets);

  // The naive loop: every minibatch goes through the frozen backbone again, 5 times over the data.
  torch::manual_seed(7);
  train::TwoPhaseFinetuner schedule(naive, config);
  encoders::EncoderImpl& encoder = naive.encoder();
  encoder.eval();
  torch::optim::SGD optimizer(encoder.head()->parameters(), torch::optim::SGDOptions(config.head_lr).momentum(config.momentum));
  for (int epoch = 0; epoch < config.head_epochs; ++epoch)
    for (const at::Tensor& batch : schedule.epoch_batches(inputs.size(0))) {
      at::Tensor features;
      {
        torch::NoGradGuard no_grad;
        features = encoder.head_input(inputs.index_select(0, batch));
      }
      optimizer.zero_grad();
      const at::Tensor logits = encoder.head()(torch::dropout(features, encoder.head_dropout(), true));
      torch::nn::functional::cross_entropy(logits, targets.index_select(0, batch)).backward();
      optimizer.step();
    }

  EXPECT_TRUE(ile::testing::equal_up_to_rounding(cached.encoder().head()->weight, naive.encoder().head()->weight));
  EXPECT_TRUE(ile::testing::equal_up_to_rounding(cached.encoder().head()->bias, naive.encoder().head()->bias));
}

// Phase 2 drops gradients between steps (train::clear_gradients) instead of zeroing them: the same weights.
TEST_F(Finetuner, PhaseTwoEqualsTheLoopThatZeroesGradients) {
  train::FinetuneConfig config;
  config.all_epochs = 2;
  config.batch_size = 4;
  descriptors::EncoderDescriptor dropping("mobilenet_v2", small_encoder()), zeroing("mobilenet_v2", small_encoder());
  dropping.encoder().set_num_classes(3);
  zeroing.encoder().set_num_classes(3);
  const at::Tensor inputs = encoders::to_input_batch(images, 32);

  torch::manual_seed(7);
  train::TwoPhaseFinetuner(dropping, config).train_all(inputs, targets);

  torch::manual_seed(7);
  train::TwoPhaseFinetuner schedule(zeroing, config);
  encoders::EncoderImpl& encoder = zeroing.encoder();
  encoder.train();
  torch::optim::SGD optimizer(encoder.parameters(), torch::optim::SGDOptions(config.all_lr).momentum(config.momentum));
  for (int epoch = 0; epoch < config.all_epochs; ++epoch)
    for (const at::Tensor& batch : schedule.epoch_batches(inputs.size(0))) {
      optimizer.zero_grad();
      at::Tensor input = inputs.index_select(0, batch);
      if (zeroing.config().channels_last) input = input.contiguous(at::MemoryFormat::ChannelsLast);
      torch::nn::functional::cross_entropy(encoder.forward(input), targets.index_select(0, batch)).backward();
      optimizer.step();
    }

  const auto expected = snapshot(zeroing.encoder());
  for (const auto& [name, tensor] : snapshot(dropping.encoder()))
    EXPECT_TRUE(torch::equal(tensor, expected.at(name))) << name;
}

TEST_F(Finetuner, PhaseOneChangesOnlyTheHead) {
  train::FinetuneConfig config;
  descriptors::EncoderDescriptor descriptor("mobilenet_v2", small_encoder());
  descriptor.encoder().set_num_classes(3);
  const at::Tensor inputs = encoders::to_input_batch(images, 32);
  calibrate(descriptor.encoder(), inputs);
  const auto before = snapshot(descriptor.encoder());
  train::TwoPhaseFinetuner(descriptor, config).train_head(inputs, targets);
  for (const auto& [name, tensor] : snapshot(descriptor.encoder())) {
    if (is_head(name))
      EXPECT_FALSE(torch::equal(tensor, before.at(name))) << name;
    else
      EXPECT_TRUE(torch::equal(tensor, before.at(name))) << name;
  }
}

TEST_F(Finetuner, PhaseTwoChangesEveryLayer) {
  train::FinetuneConfig config;
  config.all_epochs = 2;
  descriptors::EncoderDescriptor descriptor("mobilenet_v2", small_encoder());
  descriptor.encoder().set_num_classes(3);
  const auto before = snapshot(descriptor.encoder());
  train::TwoPhaseFinetuner(descriptor, config).train_all(encoders::to_input_batch(images, 32), targets);
  for (const auto& item : descriptor.encoder().named_parameters())
    EXPECT_FALSE(torch::equal(item.value(), before.at(item.key()))) << item.key();
}

TEST_F(Finetuner, UpdateGrowsTheHeadKeepingOldClassesRows) {
  train::FinetuneConfig config;
  config.head_epochs = 0;
  config.all_epochs = 0;
  descriptors::EncoderDescriptor descriptor("mobilenet_v2", small_encoder());
  descriptor.encoder().set_num_classes(2);
  const at::Tensor old_weight = descriptor.encoder().head()->weight.detach().clone();
  const int version = descriptor.version();
  train::TwoPhaseFinetuner finetuner(descriptor, config);
  EXPECT_TRUE(finetuner.update(images, labels));
  EXPECT_EQ(descriptor.encoder().num_classes(), 3);
  EXPECT_TRUE(torch::equal(descriptor.encoder().head()->weight.slice(0, 0, 2), old_weight));
  EXPECT_NE(descriptor.version(), version);
}

TEST_F(Finetuner, TheLearnerReembedsEveryCentroidAfterAnUpdate) {
  train::FinetuneConfig config;
  config.head_epochs = 1;
  config.all_epochs = 1;
  descriptors::EncoderDescriptor descriptor("mobilenet_v2", small_encoder());
  train::TwoPhaseFinetuner finetuner(descriptor, config);
  learner::Learner learner(descriptor, memory::MemoryConfig{}, &finetuner);
  data::Batch batch;
  for (std::size_t i = 0; i < images.size(); ++i) {
    data::Sample sample;
    sample.image = images[i];
    sample.label = labels[i];
    batch.push_back(sample);
  }
  const descriptors::Matrix before = descriptor.describe(images);
  learner.learn(batch);
  const descriptors::Matrix after = descriptor.describe(images);
  ASSERT_EQ(learner.memory().size(), images.size());
  for (std::size_t i = 0; i < learner.memory().size(); ++i) {
    const std::uint64_t view = learner.memory().clusters()[i].view_id;
    // views are stored in batch order, so view id i is image i
    const Eigen::RowVectorXf centroid = learner.memory().centroids().row(i);
    // up to float rounding, which scales with the embedding's largest component
    EXPECT_LE((centroid - after.row(view)).cwiseAbs().maxCoeff(), 1e-4 * after.row(view).cwiseAbs().maxCoeff())
        << "centroid " << i;
    EXPECT_GT((centroid - before.row(view)).cwiseAbs().maxCoeff(), 1e-6) << "centroid " << i << " was not re-embedded";
  }
}

TEST(SoftmaxRegression, AsAClassifierItLearnsEachBatchAndKeepsNoViews) {
  train::FinetuneConfig config;
  config.head_epochs = 100;
  config.head_lr = 0.1;
  config.batch_size = 4;
  train::SoftmaxRegression softmax(config);
  memory::Classifier& classifier = softmax;
  descriptors::Matrix rows(4, 2);
  rows << 1, 0, 0.9f, 0.1f, 0, 1, 0.1f, 0.9f;
  const std::vector<std::uint64_t> views = {7, 8, 9, 10};
  EXPECT_EQ(classifier.add(rows, {0, 0, 1, 1}, views), views);  // every view is free again
  EXPECT_EQ(softmax.parameter_count(), 2 * 2 + 2);
  const std::vector<memory::Prediction> predicted = classifier.predict(rows);
  ASSERT_EQ(predicted.size(), 4u);
  EXPECT_EQ(predicted[0].label, 0);
  EXPECT_EQ(predicted[3].label, 1);
  EXPECT_GT(predicted[3].confidence, 0.5f);
}

// No minibatch is smaller than kMinBatchNormViews (issue 30): a short last piece joins the one before, and every
// view of the epoch is in exactly one minibatch.
TEST(EpochBatches, NoMinibatchIsSmallerThanBatchNormNeeds) {
  descriptors::EncoderDescriptor descriptor("mobilenet_v2", small_encoder());
  train::FinetuneConfig config;
  config.batch_size = 32;
  train::TwoPhaseFinetuner finetuner(descriptor, config);
  for (int64_t count = train::kMinBatchNormViews; count <= 100; ++count) {
    const std::vector<at::Tensor> batches = finetuner.epoch_batches(count);
    std::vector<int64_t> seen;
    for (const at::Tensor& batch : batches) {
      EXPECT_GE(batch.size(0), train::kMinBatchNormViews) << count << " views";
      EXPECT_LT(batch.size(0), 32 + train::kMinBatchNormViews) << count << " views";
      for (int64_t i = 0; i < batch.size(0); ++i) seen.push_back(batch[i].item<int64_t>());
    }
    std::sort(seen.begin(), seen.end());
    std::vector<int64_t> all(static_cast<std::size_t>(count));
    std::iota(all.begin(), all.end(), 0);
    EXPECT_EQ(seen, all) << count << " views";
  }
  EXPECT_THROW(train::TwoPhaseFinetuner(descriptor, {5, 1e-3, 25, 1e-4, 3}), std::invalid_argument);
}

// A diverging update stops at the first non-finite value, naming the phase, epoch, minibatch and tensor.
TEST_F(Finetuner, ANonFiniteValueStopsTrainingNamingWhere) {
  descriptors::EncoderDescriptor descriptor("mobilenet_v2", small_encoder());
  train::FinetuneConfig config;
  config.batch_size = 4;
  config.head_epochs = 0;
  config.all_epochs = 3;
  config.all_lr = 1e36;
  train::TwoPhaseFinetuner finetuner(descriptor, config);
  try {
    finetuner.update(images, labels);
    ADD_FAILURE() << "a learning rate of 1e36 trained on";
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_EQ(what.rfind("phase 2 (all layers), epoch ", 0), 0u) << what;
    EXPECT_NE(what.find(" of 3, minibatch "), std::string::npos) << what;
    EXPECT_NE(what.find("not finite"), std::string::npos) << what;
  }
}

namespace {

// One phase-2 epoch of MobileNetV2 at 64 px in double precision on `world` (default settings: SyncBatchNorm,
// 32 views a step, dropout drawn for the whole minibatch), from the same seeded start in every process; returns
// the encoder's parameters and buffers.
std::vector<at::Tensor> double_epoch(dist::World& world) {
  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  torch::manual_seed(0);  // dropout's masks: every process draws the same
  descriptors::EncoderConfig config;
  config.input_size = 64;
  config.seed = 5;
  descriptors::EncoderDescriptor descriptor("mobilenet_v2", config);
  encoders::EncoderImpl& encoder = descriptor.encoder();
  encoder.set_num_classes(4);
  encoder.to(torch::kDouble);
  const at::Tensor inputs = torch::rand({64, 3, 64, 64}, at::detail::createCPUGenerator(9), torch::kDouble);
  const at::Tensor targets = torch::arange(64, torch::kLong) % 4;
  train::FinetuneConfig finetune;
  finetune.head_epochs = 0;
  finetune.all_epochs = 1;
  train::TwoPhaseFinetuner(descriptor, finetune, world).train_all(inputs, targets);
  std::vector<at::Tensor> tensors = encoder.parameters();
  for (const at::Tensor& buffer : encoder.buffers()) tensors.push_back(buffer);
  for (at::Tensor& tensor : tensors) tensor = tensor.detach().clone();
  at::set_num_threads(threads);
  return tensors;
}

}  // namespace

// 2 ranks (processes: this test run again as each rank) against 1, after the first phase-2 epoch. In float, BatchNorm
// in training turns rounding into differences larger than 1e-4 at once (1 rank on 2 threads against 1 thread
// already differs by 0.2 % of a weight; tests/cli/test-dist.cpp measures 2 ranks against that yardstick); in
// double, rounding is 1e-16, so what remains is the algorithm: the split minibatch, SyncBatchNorm and the summed
// gradients must be 1 rank's step.
TEST(DataParallelFinetune, MobileNetV2InDoubleOnTwoRanksEndsItsFirstEpochWithinOneInTenThousandOfOneRank) {
  namespace fs = std::filesystem;
  if (const char* rank = std::getenv("ILE_TEST_DOUBLE_RANK")) {  // a rank, started below
    const std::unique_ptr<dist::World> world = dist::connect(dist::from_environment({}));
    const std::vector<at::Tensor> tensors = double_epoch(*world);
    if (world->is_root()) torch::save(tensors, std::getenv("ILE_TEST_DOUBLE_OUT"));
    return;
  }
  const fs::path out = fs::temp_directory_path() / ("ile-test-double-" + std::to_string(getpid()) + ".pt");
  const auto log = [&](int r) { return fs::path(out.string() + ".rank" + std::to_string(r) + ".log"); };
  const int port = dist::free_port();
  const std::string self = fs::read_symlink("/proc/self/exe").string();
  const auto rank = [&](int r) {
    const std::string command = "env ILE_TEST_DOUBLE_RANK=1 ILE_TEST_DOUBLE_OUT=" + out.string() +
                                " WORLD_SIZE=2 RANK=" + std::to_string(r) + " MASTER_ADDR=127.0.0.1 MASTER_PORT=" +
                                std::to_string(port) + " OMP_NUM_THREADS=1 " + self +
                                " --gtest_filter=DataParallelFinetune.* > " + log(r).string() + " 2>&1";
    return std::system(command.c_str());
  };
  auto other = std::async(std::launch::async, rank, 1);
  const int status0 = rank(0), status1 = other.get();
  for (const int r : {0, 1}) {
    std::ifstream in(log(r));
    const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    EXPECT_EQ(r == 0 ? status0 : status1, 0) << "rank " << r << ":\n" << text;
    fs::remove(log(r));
  }
  ASSERT_TRUE(status0 == 0 && status1 == 0);
  std::vector<at::Tensor> two;
  torch::load(two, out.string());
  fs::remove(out);
  const std::vector<at::Tensor> one = double_epoch(dist::alone());
  ASSERT_EQ(one.size(), two.size());
  double worst = 0;
  for (std::size_t i = 0; i < one.size(); ++i) {
    if (!one[i].is_floating_point()) {
      EXPECT_TRUE(one[i].equal(two[i])) << "tensor " << i;
      continue;
    }
    // Some BatchNorm statistics are zeros up to rounding (largest value ~1e-12): relative to them, rounding alone
    // is 1e-4, so values below 1e-8 count as zeros.
    const double scale = std::max(1e-8, one[i].abs().max().item<double>());
    worst = std::max(worst, (one[i] - two[i]).abs().max().item<double>() / scale);
  }
  std::printf("largest difference of an encoder tensor, relative to its largest value: %.3g\n", worst);
  EXPECT_LT(worst, 1e-4);
}
