// Worlds of ranks on 127.0.0.1, each rank a thread with its own TCPStore client and Gloo group.
#include "ile/dist/agent_store.h"
#include "ile/dist/world.h"
#include "ile/encoders/batch_norm.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <fstream>
#include <sstream>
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

// Runs `body(world)` on `size` ranks at once, meeting at `port`; returns each rank's exception message ("" when
// it returned).
std::vector<std::string> on_ranks_at(int size, int port, const std::function<void(World&)>& body,
                                     int timeout_seconds = 30) {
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

std::vector<std::string> on_ranks(int size, const std::function<void(World&)>& body, int timeout_seconds = 30) {
  return on_ranks_at(size, free_port(), body, timeout_seconds);
}

TEST(Shard, SplitsContiguouslyWithTheRemainderFirst) {
  using Rows = std::pair<int64_t, int64_t>;
  EXPECT_EQ(ile::dist::shard(10, 0, 3), Rows(0, 4));
  EXPECT_EQ(ile::dist::shard(10, 1, 3), Rows(4, 7));
  EXPECT_EQ(ile::dist::shard(10, 2, 3), Rows(7, 10));
  EXPECT_EQ(ile::dist::shard(1, 1, 2), Rows(1, 1));
}

TEST(World, OfOneIsTheIdentity) {
  World& world = ile::dist::alone();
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
    for (const bool overlap : {false, true}) {
      at::Tensor used = torch::zeros({2}, torch::requires_grad());
      at::Tensor unused = torch::zeros({1}, torch::requires_grad());
      ile::dist::GradientReducer reducer(world, {used, unused}, overlap);
      (used * (world.rank() + 1.0)).sum().backward();  // unused gets no gradient here
      reducer.finish();
      EXPECT_TRUE(used.grad().equal(torch::full({2}, 3.0)));
      ASSERT_TRUE(unused.grad().defined());
      EXPECT_TRUE(unused.grad().equal(torch::zeros({1})));
    }
  });
  for (const std::string& error : errors) EXPECT_EQ(error, "");
}

// With overlap a bucket is summed as soon as its gradients are in: a second backward before finish() would add
// into a sum already made (or being made), so it is refused.
TEST(World, ASecondBackwardBeforeFinishIsRefusedNotAddedToASumInFlight) {
  const auto errors = on_ranks(2, [](World& world) {
    at::Tensor weight = torch::ones({3}, torch::requires_grad());
    ile::dist::GradientReducer reducer(world, {weight}, true);
    const at::Tensor loss = (weight * 2).sum();
    loss.backward({}, /*retain_graph=*/true);
    EXPECT_EQ(reducer.buckets(), 1U);
    try {
      loss.backward();
      ADD_FAILURE() << "a second backward was summed";
    } catch (const std::exception& e) {
      EXPECT_NE(std::string(e.what()).find("call finish() after each backward"), std::string::npos) << e.what();
    }
    reducer.finish();
    EXPECT_TRUE(weight.grad().equal(torch::full({3}, 4.0)));  // the first backward's, summed over 2 ranks
  });
  for (const std::string& error : errors) EXPECT_EQ(error, "");
}

// A network of several buckets on 3 ranks (Gloo's ring then adds in an order that depends on where a float lies in
// its message): the overlapped reduction starts buckets during backward and gives every rank the same gradients,
// bit for bit, as reducing the same buckets after backward, two steps in a row.
TEST(World, OverlappedGradientSumsAreThoseReducedAfterBackward) {
  const auto errors = on_ranks(3, [](World& world) {
    // The ranks are threads of one process: random numbers come from generators of their own.
    torch::nn::Sequential after(torch::nn::Linear(64, 512), torch::nn::ReLU(), torch::nn::Linear(512, 1024),
                                   torch::nn::ReLU(), torch::nn::Linear(1024, 1024), torch::nn::ReLU(),
                                   torch::nn::Linear(1024, 1024), torch::nn::ReLU(), torch::nn::Linear(1024, 1024),
                                   torch::nn::ReLU(), torch::nn::Linear(1024, 10));
    torch::nn::Sequential overlapped(std::dynamic_pointer_cast<torch::nn::SequentialImpl>(after->clone()));
    ile::dist::GradientReducer after_backward(world, after->parameters(), false);
    ile::dist::GradientReducer during_backward(world, overlapped->parameters(), true);
    ASSERT_GE(during_backward.buckets(), 3U);
    for (int step = 0; step < 2; ++step) {
      const at::Tensor input = torch::randn({16, 64}, at::detail::createCPUGenerator(100 * step + world.rank()));
      for (auto* net : {&after, &overlapped}) {
        (*net)->zero_grad(true);
        (*net)->forward(input).square().mean().backward();
      }
      after_backward.finish();
      during_backward.finish();
      EXPECT_EQ(after_backward.started_during_backward(), 0U);
      // Every gradient arrives during backward, so every bucket starts there (the last with the first layer's).
      EXPECT_EQ(during_backward.started_during_backward(), during_backward.buckets());
      std::vector<at::Tensor> gradients;
      for (std::size_t i = 0; i < after->parameters().size(); ++i) {
        EXPECT_TRUE(after->parameters()[i].grad().equal(overlapped->parameters()[i].grad())) << "parameter " << i;
        gradients.push_back(after->parameters()[i].grad().clone());
      }
      // Every rank holds the same sums: rank 0's, broadcast, equal them.
      std::vector<at::Tensor> root = gradients;
      for (at::Tensor& g : root) g = g.clone();
      world.broadcast_from_root(root, "rank 0's gradients");
      for (std::size_t i = 0; i < root.size(); ++i) EXPECT_TRUE(root[i].equal(gradients[i])) << "parameter " << i;
    }
  });
  for (const std::string& error : errors) EXPECT_EQ(error, "");
}

// Each rank normalises its slice with the whole minibatch's statistics, and the gradients that reach each slice
// are those of BatchNorm2d over the whole minibatch: outputs, input, weight and bias gradients and running
// statistics, on uneven slices and in channels_last. The test also runs on ATen's and oneDNN's AVX2 kernels.
struct SyncBatchNormCase {
  int ranks;
  int64_t views;
  bool channels_last;
};

class SyncBatchNorm : public ::testing::TestWithParam<SyncBatchNormCase> {};

TEST_P(SyncBatchNorm, OverRanksTrainsAsBatchNorm2dOnTheWholeMinibatch) {
  const SyncBatchNormCase c = GetParam();
  const auto format = c.channels_last ? at::MemoryFormat::ChannelsLast : at::MemoryFormat::Contiguous;
  torch::manual_seed(5);
  const at::Tensor input = (torch::randn({c.views, 6, 5, 5}) * 2 + 1).contiguous(format);
  const at::Tensor upstream = torch::randn({c.views, 6, 5, 5});
  torch::nn::BatchNorm2d plain(6);
  {
    torch::NoGradGuard no_grad;
    plain->weight.uniform_(0.5, 1.5);
    plain->bias.uniform_(-1, 1);
  }
  const at::Tensor whole = input.clone().requires_grad_();
  const at::Tensor expected = plain(whole);
  (expected * upstream).sum().backward();

  const auto errors = on_ranks(c.ranks, [&](World& world) {
    ile::encoders::SyncableBatchNorm2d synced(6);
    {
      torch::NoGradGuard no_grad;
      synced->weight.copy_(plain->weight);
      synced->bias.copy_(plain->bias);
    }
    const ile::encoders::StatisticsReducer reducer = [&](at::Tensor& statistics) {
      std::vector<at::Tensor> tensors{statistics};
      world.all_reduce_sum(tensors, "test statistics");
    };
    synced->set_reducer(&reducer);
    const auto [begin, end] = ile::dist::shard(c.views, world.rank(), world.size());
    const at::Tensor x = input.slice(0, begin, end).contiguous(format).requires_grad_();
    const at::Tensor y = synced(x);
    EXPECT_TRUE(y.is_contiguous(format));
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
    EXPECT_EQ(synced->num_batches_tracked.item<int64_t>(), 1);
  });
  for (const std::string& error : errors) EXPECT_EQ(error, "");
}

INSTANTIATE_TEST_SUITE_P(World, SyncBatchNorm,
                         ::testing::Values(SyncBatchNormCase{2, 7, false}, SyncBatchNormCase{2, 7, true},
                                           SyncBatchNormCase{3, 11, false}, SyncBatchNormCase{3, 10, true}));

// What connect() throws, and how long it took.
std::pair<std::string, double> failed_join(const WorldConfig& config) {
  const auto start = std::chrono::steady_clock::now();
  std::string what = "(joined)";
  try {
    ile::dist::connect(config);
  } catch (const std::runtime_error& e) {
    what = e.what();
  }
  return {what, std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count()};
}

// Every wait of joining ends within dist.timeout and a few seconds, saying what it waited for (issue 30).
TEST(World, APeerThatNeverJoinsFailsTheRendezvousNamingTheAddress) {
  const int port = free_port();
  const auto [what, seconds] = failed_join(rank_config(0, 2, port, 3));
  EXPECT_NE(what.find("rank 0 of 2 could not join the world at 127.0.0.1:" + std::to_string(port) +
                      " within 3 s: waited for rank(s) 1 to join"),
            std::string::npos)
      << what;
  EXPECT_LT(seconds, 3 + 2.0);
  EXPECT_EQ(what.find('\n'), std::string::npos) << "no LibTorch backtrace: " << what;
}

TEST(World, ARankWithoutRankZeroFailsWithinTheTimeout) {
  const auto [what, seconds] = failed_join(rank_config(1, 2, free_port(), 3));
  EXPECT_NE(what.find("waited for a connection to rank 0's store"), std::string::npos) << what;
  EXPECT_GT(seconds, 2.5) << "a rank started before rank 0 waits for it";
  EXPECT_LT(seconds, 3 + 3.0);
}

// Something that accepts connections and never answers (the kernel completes the handshake for a socket that
// listens and never accepts): the rank gives up within the timeout instead of reading forever.
TEST(World, AStoreThatAcceptsButNeverAnswersFailsWithinTheTimeout) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t length = sizeof address;
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof address), 0);
  ASSERT_EQ(::listen(fd, 8), 0);
  ASSERT_EQ(::getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length), 0);
  const auto [what, seconds] = failed_join(rank_config(1, 2, ntohs(address.sin_port), 3));
  ::close(fd);
  EXPECT_NE(what.find("does not answer as a c10d store"), std::string::npos) << what;
  EXPECT_LT(seconds, 3 + 3.0);
}

TEST(World, ARankNumberTakenTwiceIsRefusedByName) {
  const int port = free_port();
  std::vector<std::future<std::string>> ranks;
  for (const int rank : {0, 1, 1})
    ranks.push_back(std::async(std::launch::async, [=] {
      try {
        std::unique_ptr<World> world = ile::dist::connect(rank_config(rank, 2, port, 10));
        world->all_gather_text("hello", std::to_string(rank));
        // The store lives until the duplicate, which may retry a refused connection for a second, has joined.
        std::this_thread::sleep_for(std::chrono::seconds(4));
        return std::string();
      } catch (const std::exception& e) {
        return std::string(e.what());
      }
    }));
  std::vector<std::string> errors;
  for (auto& rank : ranks) errors.push_back(rank.get());
  EXPECT_EQ(errors[0], "");
  const std::string duplicate = errors[1].empty() ? errors[2] : errors[1];
  EXPECT_TRUE(errors[1].empty() != errors[2].empty()) << errors[1] << " | " << errors[2];
  EXPECT_NE(duplicate.find("rank 1 of 2 is already in the world at 127.0.0.1:" + std::to_string(port) +
                           ": another process was started with the same RANK"),
            std::string::npos)
      << duplicate;
}

// The local addresses of the sockets listening on `port` (from /proc/net/tcp and tcp6, in their hex form).
std::vector<std::string> listening_on(int port) {
  std::vector<std::string> addresses;
  char wanted[8];
  std::snprintf(wanted, sizeof wanted, ":%04X", port);
  for (const char* table : {"/proc/net/tcp", "/proc/net/tcp6"}) {
    std::ifstream in(table);
    std::string line;
    std::getline(in, line);  // header
    while (std::getline(in, line)) {
      std::istringstream fields(line);
      std::string slot, local, remote, state;
      fields >> slot >> local >> remote >> state;
      if (state == "0A" && local.size() > 5 && local.substr(local.size() - 5) == wanted)  // 0A: LISTEN
        addresses.push_back(local.substr(0, local.size() - 5));
    }
  }
  return addresses;
}

// A world on loopback listens on loopback alone: rank 0's store is not reachable from the network (issue 30).
TEST(World, TheStoreOfAWorldOnLoopbackListensOnLoopbackOnly) {
  const int port = free_port();
  std::vector<std::string> listening;
  const auto errors = on_ranks_at(2, port, [&](World& world) {
    if (world.rank() == 0) listening = listening_on(port);
    world.all_gather_text("listened", "");
  });
  for (const std::string& error : errors) EXPECT_EQ(error, "");
  ASSERT_FALSE(listening.empty()) << "nothing listens on the store's port";
  for (const std::string& address : listening)  // 127.0.0.1, or ::ffff:127.0.0.1 as /proc shows them
    EXPECT_TRUE(address == "0100007F" || address == "0000000000000000FFFF00000100007F") << address;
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

// The direct exchange that sums small tensors checks that every rank sent as many bytes as it did.
TEST(World, RanksThatSumSmallTensorsOfDifferentSizesFailNamingBoth) {
  const auto errors = on_ranks(2, [](World& world) {
    std::vector<at::Tensor> tensors{torch::ones({world.rank() == 0 ? 8 : 16})};
    world.all_reduce_sum(tensors, "BatchNorm statistics");
  }, 10);
  EXPECT_NE(errors[0].find("dist: all_reduce of BatchNorm statistics failed on rank 0 of 2"), std::string::npos)
      << errors[0];
  EXPECT_NE(errors[0].find("rank 1 sent 64 bytes where this rank sent 32: the ranks do not run the same collectives"), std::string::npos) << errors[0];
  EXPECT_NE(errors[1].find("rank 0 sent 32 bytes where this rank sent 64"), std::string::npos) << errors[1];
}

// A peer that leaves during the direct exchange (its connections close) fails the rank at once, naming it, well
// before the timeout.
TEST(World, APeerThatLeavesDuringASmallAllReduceIsNamedBeforeTheTimeout) {
  const auto start = std::chrono::steady_clock::now();
  const auto errors = on_ranks(2, [](World& world) {
    if (world.rank() == 1) return;  // its world closes its connections
    std::this_thread::sleep_for(std::chrono::milliseconds(500));
    std::vector<at::Tensor> tensors{torch::ones({8})};
    world.all_reduce_sum(tensors, "BatchNorm statistics");
  }, 60);
  EXPECT_NE(errors[0].find("dist: all_reduce of BatchNorm statistics failed on rank 0 of 2: rank 1 stopped"),
            std::string::npos)
      << errors[0];
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(20));
}

// An exception in one of Gloo's own threads (its transport's, when ranks send a large collective of different
// sizes) ends the rank with the named error and exit status 1 instead of an abort.
TEST(WorldDeathTest, AGlooThreadThatFailsEndsTheRankNamingTheCollectiveNotByASignal) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  EXPECT_EXIT(on_ranks(2, [](World& world) {
                std::vector<at::Tensor> tensors{torch::ones({world.rank() == 0 ? 100000 : 1000000})};
                world.all_reduce_sum(tensors, "mismatched gradients");
              }, 10),
              ::testing::ExitedWithCode(1),
              "dist: all_reduce of mismatched gradients failed on rank [01] of 2: a Gloo or store thread stopped");
}

// torchrun's agent store: the launcher serves it, every rank (rank 0 too) is a client, and an attempt's keys sit
// below /worker/attempt_N, so that the ranks of a restart never read what an earlier attempt left. The store
// outlives the ranks.
TEST(World, RanksOfAnAttemptMeetInTheLaunchersStoreBelowTheirOwnPrefix) {
  const int port = free_port();
  WorldConfig where = rank_config(0, 2, port, 30);
  ile::dist::AgentStore store(where, true);
  for (const int attempt : {0, 1}) {
    std::vector<std::future<std::string>> ranks;
    for (int rank = 0; rank < 2; ++rank)
      ranks.push_back(std::async(std::launch::async, [=] {
        try {
          WorldConfig config = rank_config(rank, 2, port, 30);
          config.agent_store = true;
          config.attempt = attempt;
          std::unique_ptr<World> world = ile::dist::connect(config);
          std::vector<at::Tensor> values{at::full({3}, double(rank + 1))};
          world->all_reduce_sum(values, "a test tensor");
          if (values[0].sum().item<double>() != 9.0) return std::string("wrong sum");
          return std::string();
        } catch (const std::exception& e) {
          return std::string(e.what());
        }
      }));
    for (auto& rank : ranks) EXPECT_EQ(rank.get(), "") << "attempt " << attempt;
    EXPECT_TRUE(store.get("/worker/attempt_" + std::to_string(attempt) + "/ile/joined").has_value()) << attempt;
  }
  EXPECT_FALSE(store.get("ile/joined").has_value());  // nothing outside the attempts' prefixes
  setenv("TORCHELASTIC_USE_AGENT_STORE", "True", 1);
  setenv("TORCHELASTIC_RESTART_COUNT", "2", 1);
  const WorldConfig config = ile::dist::from_environment({});
  EXPECT_TRUE(config.agent_store);
  EXPECT_EQ(config.attempt, 2);
  unsetenv("TORCHELASTIC_USE_AGENT_STORE");
  unsetenv("TORCHELASTIC_RESTART_COUNT");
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
