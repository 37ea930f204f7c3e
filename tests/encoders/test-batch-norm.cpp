// SyncableBatchNorm2d: BatchNorm2d itself without a reducer, and with one the same numbers computed from the
// summed statistics (here a world of one: the reducer returns its input).
#include "ile/encoders/batch_norm.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

namespace {

using ile::encoders::SyncableBatchNorm2d;

TEST(SyncableBatchNorm, WithAnIdentityReducerTrainsAsBatchNorm2d) {
  torch::manual_seed(3);
  SyncableBatchNorm2d synced(5);
  torch::nn::BatchNorm2d plain(5);
  {
    torch::NoGradGuard no_grad;
    synced->weight.uniform_(0.5, 1.5);
    synced->bias.uniform_(-1, 1);
    plain->weight.copy_(synced->weight);
    plain->bias.copy_(synced->bias);
  }
  const ile::encoders::StatisticsReducer identity = [](const torch::Tensor& local) { return local * 1; };
  synced->set_reducer(&identity);
  // Activations with a mean far from 0, where a one-pass variance loses the most.
  const torch::Tensor input = torch::randn({6, 5, 7, 7}) * 3 + 4;
  const torch::Tensor upstream = torch::randn({6, 5, 7, 7});
  for (int step = 0; step < 2; ++step) {
    const torch::Tensor x1 = input.clone().requires_grad_(), x2 = input.clone().requires_grad_();
    const torch::Tensor y1 = synced(x1), y2 = plain(x2);
    EXPECT_TRUE(torch::allclose(y1, y2, 1e-4, 1e-4)) << (y1 - y2).abs().max().item<float>();
    (y1 * upstream).sum().backward();
    (y2 * upstream).sum().backward();
    EXPECT_TRUE(torch::allclose(x1.grad(), x2.grad(), 1e-4, 1e-4)) << (x1.grad() - x2.grad()).abs().max().item<float>();
    EXPECT_TRUE(torch::allclose(synced->weight.grad(), plain->weight.grad(), 1e-4, 1e-3));
    EXPECT_TRUE(torch::allclose(synced->bias.grad(), plain->bias.grad(), 1e-4, 1e-3));
  }
  EXPECT_TRUE(torch::allclose(synced->running_mean, plain->running_mean, 1e-5, 1e-5));
  EXPECT_TRUE(torch::allclose(synced->running_var, plain->running_var, 1e-4, 1e-5));
  EXPECT_EQ(synced->num_batches_tracked.item<int64_t>(), 2);
}

TEST(SyncableBatchNorm, WithoutAReducerOrInEvalModeIsBatchNorm2d) {
  torch::manual_seed(4);
  SyncableBatchNorm2d synced(3);
  torch::nn::BatchNorm2d plain(3);
  const torch::Tensor input = torch::randn({4, 3, 5, 5});
  EXPECT_TRUE(synced(input).equal(plain(input)));
  const ile::encoders::StatisticsReducer identity = [](const torch::Tensor& local) { return local * 1; };
  synced->set_reducer(&identity);
  synced->eval();
  plain->eval();
  EXPECT_TRUE(synced(input).equal(plain(input)));
}

}  // namespace
