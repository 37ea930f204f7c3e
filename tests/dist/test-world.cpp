// Worlds of ranks on 127.0.0.1, each rank a thread with its own TCPStore client and Gloo group.
#include "ile/dist/world.h"
#include "ile/encoders/batch_norm.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <chrono>
#include <functional>
#include <future>
#include <thread>

namespace {

using ile::dist::World;
using ile::dist::WorldConfig;
using ile::dist::free_port;

WorldConfig rank_config(int rank, int size, int port, int timeout_seconds = 30) {
  WorldConfig config;
  config.world_size = size;
  config.rank = rank;
  config.master_port = port;
  config.timeout_seconds = timeout_seconds;
  return config;
}

// Runs `body(world)` on `size` ranks at once; returns each rank's exception message ("" when it returned).
std::vector<std::string> on_ranks(int size, const std::function<void(World&)>& body, int timeout_seconds = 30) {
  const int port = free_port();
  std::vector<std::future<std::string>> ranks;
  for (int rank = 0; rank < size; ++rank)
    ranks.push_back(std::async(std::launch::async, [=] {
      try {
        std::unique_ptr<World> world = ile::dist::connect(rank_config(rank, size, port, timeout_seconds));
        body(*world);
        return std::string();
      } catch (const std::exception& e) {
        return std::string(e.what());
      }
    }));
  std::vector<std::string> errors;
  for (auto& rank : ranks) errors.push_back(rank.get());
  return errors;
}

TEST(Shard, SplitsContiguouslyWithTheRemainderFirst) {
  using Rows = std::pair<int64_t, int64_t>;
  EXPECT_EQ(ile::dist::shard(10, 0, 3), Rows(0, 4));
  EXPECT_EQ(ile::dist::shard(10, 1, 3), Rows(4, 7));
  EXPECT_EQ(ile::dist::shard(10, 2, 3), Rows(7, 10));
  EXPECT_EQ(ile::dist::shard(1, 1, 2), Rows(1, 1));
}

TEST(World, OfOneIsTheIdentity) {
  World& world = ile::dist::world();
  EXPECT_EQ(world.size(), 1);
  std::vector<at::Tensor> tensors{torch::ones({3})};
  world.all_reduce_sum(tensors, "test");
  EXPECT_TRUE(tensors[0].equal(torch::ones({3})));
  EXPECT_EQ(world.all_gather_text("key", "text"), std::vector<std::string>{"text"});
}

TEST(World, SumsGathersAndBroadcastsOverThreeRanks) {
  const auto errors = on_ranks(3, [](World& world) {
    const double r = world.rank();
    // Tensors of different shapes go in one message and come back in their shapes.
    std::vector<at::Tensor> tensors{torch::full({2, 2}, r), torch::full({3}, 10 * r)};
    world.all_reduce_sum(tensors, "test tensors");
    EXPECT_TRUE(tensors[0].equal(torch::full({2, 2}, 3.0)));
    EXPECT_TRUE(tensors[1].equal(torch::full({3}, 30.0)));

    at::Tensor most = torch::full({1}, r);
    world.all_reduce_max(most, "test maximum");
    EXPECT_EQ(most.item<float>(), 2.0F);

    // Uneven parts: rank r gives r + 1 rows of value r.
    const at::Tensor part = torch::full({world.rank() + 1, 2}, r);
    const at::Tensor all = world.all_gather_rows(part, {1, 2, 3}, "test rows");
    EXPECT_TRUE(all.equal(torch::tensor({0.F, 0.F, 1.F, 1.F, 1.F, 1.F, 2.F, 2.F, 2.F, 2.F, 2.F, 2.F}).view({6, 2})));

    std::vector<at::Tensor> state{torch::full({4}, r)};
    world.broadcast_from_root(state, "test state");
    EXPECT_TRUE(state[0].equal(torch::zeros({4})));

    EXPECT_EQ(world.all_gather_text("config", "rank " + std::to_string(world.rank())),
              (std::vector<std::string>{"rank 0", "rank 1", "rank 2"}));
  });
  for (const std::string& error : errors) EXPECT_EQ(error, "");
}

TEST(World, GradientsOfParametersWithoutOneCountAsZeros) {
  const auto errors = on_ranks(2, [](World& world) {
    at::Tensor used = torch::zeros({2}, torch::requires_grad());
    at::Tensor unused = torch::zeros({1}, torch::requires_grad());
    (used * (world.rank() + 1.0)).sum().backward();  // unused gets no gradient here
    ile::dist::all_reduce_gradients(world, {used, unused});
    EXPECT_TRUE(used.grad().equal(torch::full({2}, 3.0)));
    ASSERT_TRUE(unused.grad().defined());
    EXPECT_TRUE(unused.grad().equal(torch::zeros({1})));
  });
  for (const std::string& error : errors) EXPECT_EQ(error, "");
}

// Each rank normalises its slice with the whole minibatch's statistics, and the gradients that reach each slice
// are those of BatchNorm2d over the whole minibatch (uneven slices: 4 and 3 views).
TEST(World, SyncBatchNormOverTwoRanksTrainsAsBatchNorm2dOnTheWholeMinibatch) {
  torch::manual_seed(5);
  const at::Tensor input = torch::randn({7, 4, 5, 5}) * 2 + 1, upstream = torch::randn({7, 4, 5, 5});
  torch::nn::BatchNorm2d plain(4);
  {
    torch::NoGradGuard no_grad;
    plain->weight.uniform_(0.5, 1.5);
    plain->bias.uniform_(-1, 1);
  }
  const at::Tensor whole = input.clone().requires_grad_();
  const at::Tensor expected = plain(whole);
  (expected * upstream).sum().backward();

  const auto errors = on_ranks(2, [&](World& world) {
    ile::encoders::SyncableBatchNorm2d synced(4);
    {
      torch::NoGradGuard no_grad;
      synced->weight.copy_(plain->weight);
      synced->bias.copy_(plain->bias);
    }
    const ile::encoders::StatisticsReducer reducer = [&](const at::Tensor& local) {
      return ile::dist::differentiable_sum(world, local, "test statistics");
    };
    synced->set_reducer(&reducer);
    const auto [begin, end] = ile::dist::shard(7, world.rank(), 2);
    const at::Tensor x = input.slice(0, begin, end).clone().requires_grad_();
    const at::Tensor y = synced(x);
    EXPECT_TRUE(torch::allclose(y, expected.slice(0, begin, end), 1e-5, 1e-5));
    (y * upstream.slice(0, begin, end)).sum().backward();
    EXPECT_TRUE(torch::allclose(x.grad(), whole.grad().slice(0, begin, end), 1e-4, 1e-5))
        << (x.grad() - whole.grad().slice(0, begin, end)).abs().max().item<float>();
    std::vector<at::Tensor> summed{synced->weight.grad(), synced->bias.grad()};
    world.all_reduce_sum(summed, "test gradients");
    EXPECT_TRUE(torch::allclose(summed[0], plain->weight.grad(), 1e-4, 1e-4));
    EXPECT_TRUE(torch::allclose(summed[1], plain->bias.grad(), 1e-4, 1e-4));
    EXPECT_TRUE(torch::allclose(synced->running_mean, plain->running_mean, 1e-5, 1e-6));
    EXPECT_TRUE(torch::allclose(synced->running_var, plain->running_var, 1e-5, 1e-6));
  });
  for (const std::string& error : errors) EXPECT_EQ(error, "");
}

TEST(World, APeerThatNeverJoinsFailsTheRendezvousNamingTheAddress) {
  const auto start = std::chrono::steady_clock::now();
  const int port = free_port();
  try {
    ile::dist::connect(rank_config(0, 2, port, 2));
    FAIL() << "joined a world whose rank 1 never came";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("rank 0 of 2 could not join the world at 127.0.0.1:" +
                                         std::to_string(port) + " within 2 s"),
              std::string::npos)
        << e.what();
  }
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(30));
}

TEST(World, ACollectiveAPeerNeverEntersFailsWithinTheTimeoutNamingIt) {
  const auto start = std::chrono::steady_clock::now();
  const auto errors = on_ranks(2, [](World& world) {
    if (world.rank() == 1) {
      std::this_thread::sleep_for(std::chrono::seconds(6));  // hangs past rank 0's timeout, then leaves
      return;
    }
    std::vector<at::Tensor> tensors{torch::ones({8})};
    world.all_reduce_sum(tensors, "phase-2 gradients");
  }, 3);
  EXPECT_NE(errors[0].find("dist: all_reduce of phase-2 gradients failed on rank 0 of 2"), std::string::npos)
      << errors[0];
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(30));
}

TEST(Environment, TorchrunVariablesOverrideDefaultsAndBadOnesAreNamed) {
  setenv("WORLD_SIZE", "4", 1);
  setenv("RANK", "3", 1);
  setenv("MASTER_ADDR", "10.0.0.7", 1);
  setenv("MASTER_PORT", "29555", 1);
  const WorldConfig config = ile::dist::from_environment({});
  EXPECT_EQ(config.world_size, 4);
  EXPECT_EQ(config.rank, 3);
  EXPECT_EQ(config.master_addr, "10.0.0.7");
  EXPECT_EQ(config.master_port, 29555);
  setenv("MASTER_PORT", "70000", 1);
  try {
    ile::dist::from_environment({});
    FAIL() << "accepted MASTER_PORT=70000";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("MASTER_PORT=70000"), std::string::npos) << e.what();
  }
  for (const char* name : {"WORLD_SIZE", "RANK", "MASTER_ADDR", "MASTER_PORT"}) unsetenv(name);
}

}  // namespace
