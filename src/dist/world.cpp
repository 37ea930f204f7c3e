#include "ile/dist/world.h"

#include "store.h"

#include <ATen/ATen.h>
#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <gloo/rendezvous/context.h>
#include <gloo/transport/buffer.h>
#include <gloo/transport/pair.h>

#include <spdlog/spdlog.h>

#include <arpa/inet.h>
#include <dlfcn.h>
#include <netdb.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <limits>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <thread>

namespace ile::dist {

namespace {

int environment_int(const char* name, int fallback, long low, long high) {
  const char* text = std::getenv(name);
  if (text == nullptr || *text == '\0') return fallback;
  char* end = nullptr;
  errno = 0;
  const long value = std::strtol(text, &end, 10);
  if (errno != 0 || *end != '\0' || value < low || value > high)
    throw std::invalid_argument(std::string("environment variable ") + name + "=" + text +
                                ": expected a whole number in [" + std::to_string(low) + ", " +
                                std::to_string(high) + "]");
  return static_cast<int>(value);
}

// Tensors of any shapes as one contiguous buffer, and back: Gloo's collectives take one tensor per call (a
// list means replicas of one tensor), and one large message beats many small ones.
at::Tensor flatten(const std::vector<at::Tensor>& tensors) {
  std::vector<at::Tensor> flat;
  flat.reserve(tensors.size());
  for (const at::Tensor& tensor : tensors) flat.push_back(tensor.reshape({-1}));
  return at::cat(flat);
}

void unflatten_into(const at::Tensor& flat, std::vector<at::Tensor>& tensors) {
  int64_t offset = 0;
  for (at::Tensor& tensor : tensors) {
    tensor.copy_(flat.slice(0, offset, offset + tensor.numel()).view(tensor.sizes()));
    offset += tensor.numel();
  }
}

struct Done final : PendingCollective {
  void wait() override {}
};

class SoloWorld final : public World {
 public:
  SoloWorld() : World(WorldConfig{}) {}
  int rank() const override { return 0; }
  int size() const override { return 1; }
  void all_reduce_sum(std::vector<at::Tensor>&, const std::string&) override {}
  std::unique_ptr<PendingCollective> start_all_reduce_sum(at::Tensor, const std::string&) override {
    return std::make_unique<Done>();
  }
  void all_reduce_max(at::Tensor&, const std::string&) override {}
  void broadcast_from_root(std::vector<at::Tensor>&, const std::string&) override {}
  at::Tensor all_gather_rows(const at::Tensor& part, const std::vector<int64_t>&, const std::string&) override {
    return part;
  }
  std::vector<std::string> all_gather_text(const std::string&, const std::string& text) override { return {text}; }
  int64_t heartbeats(int) const override { return 0; }
};

struct DuplicateRank : std::runtime_error {
  using std::runtime_error::runtime_error;
};

constexpr auto kBeat = std::chrono::seconds(1);
// Long enough for a live rank to beat twice even on a loaded machine.
constexpr auto kSilence = std::chrono::seconds(3);

std::string beat_key(int rank) { return "beat/" + std::to_string(rank); }

// What this process's world was doing, for the error an exception escaping one of Gloo's or the store's threads
// gives. Nothing catches there: std::terminate would abort the rank (SIGABRT) with only Gloo's text, such as
// "op.preamble.length <= op.nbytes" when ranks send different sizes.
struct Activity {
  std::mutex mutex;
  std::string collective;
  int rank = 0, size = 1;
};

Activity& activity() {
  static Activity current;
  return current;
}

[[noreturn]] void exit_naming_the_collective() {
  std::string cause = "std::terminate without an exception";
  if (const std::exception_ptr failure = std::current_exception()) {
    try {
      std::rethrow_exception(failure);
    } catch (const std::exception& e) {
      cause = error_text(e);
    } catch (...) {
      cause = "an exception of unknown type";
    }
  }
  Activity& a = activity();
  const std::unique_lock lock(a.mutex, std::try_to_lock);  // the failing thread may hold it
  const std::string collective = lock.owns_lock() && !a.collective.empty() ? a.collective : "the world's traffic";
  std::fprintf(stderr, "dist: %s failed on rank %d of %d: a Gloo or store thread stopped: %s\n", collective.c_str(),
               a.rank, a.size, cause.c_str());
  std::fflush(stderr);
  std::_Exit(1);
}

// Ranks that call one collective with different sizes: they all live, so their heartbeats say nothing.
struct Disagreement : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Sums of small tensors (SyncBatchNorm's statistics: a few KB, twice per layer and SGD step) by a direct exchange:
// every rank sends its tensor to every peer over Gloo pairs of its own in sync mode, where the calling thread
// writes and reads the sockets itself, and adds the N tensors in rank order, so that every rank gets the same
// bits. ProcessGroupGloo's ring hands each collective to its worker thread and takes 2 (N - 1) steps through the
// transport's event loop: 300-400 us for 64 floats on loopback here, against 10-20 us this way.
class DirectSums {
 public:
  // Every rank writes before it reads, so a message must fit the sockets' buffers (Linux: 128 KiB to receive).
  static constexpr std::size_t kMaxBytes = 32 << 10;

  DirectSums(const c10::intrusive_ptr<c10d::Store>& store, std::shared_ptr<gloo::transport::Device> device,
             int rank, int size, std::chrono::milliseconds timeout)
      : rank_(rank), context_(std::make_shared<gloo::rendezvous::Context>(rank, size)), mine_(kMaxBytes) {
    context_->setTimeout(timeout);
    c10d::ProcessGroupGloo::GlooStore gloo_store(store);
    context_->connectFullMesh(gloo_store, device);
    for (int peer = 0; peer < size; ++peer) {
      theirs_.emplace_back(peer == rank ? 0 : kMaxBytes);
      if (peer == rank) {
        sends_.emplace_back();
        receives_.emplace_back();
        continue;
      }
      const std::unique_ptr<gloo::transport::Pair>& pair = context_->getPair(peer);
      pair->setSync(true, /*busyPoll=*/false);  // a rank that waits leaves its core to the others
      sends_.push_back(pair->createSendBuffer(kSlot, mine_.data(), kMaxBytes));
      receives_.push_back(pair->createRecvBuffer(kSlot, theirs_.back().data(), kMaxBytes));
    }
  }

  static bool fits(const at::Tensor& flat) {
    return kHeader + static_cast<std::size_t>(flat.numel()) * flat.element_size() <= kMaxBytes;
  }

  // `flat`, contiguous and fitting, summed over the ranks in place. Each message starts with its length, so that
  // ranks calling with different sizes fail naming both instead of adding mismatched bytes.
  void sum(at::Tensor& flat) {
    const std::uint64_t bytes = static_cast<std::uint64_t>(flat.numel()) * flat.element_size();
    std::memcpy(mine_.data(), &bytes, kHeader);
    std::memcpy(mine_.data() + kHeader, flat.data_ptr(), bytes);
    const int size = static_cast<int>(sends_.size());
    for (int peer = 0; peer < size; ++peer)
      if (peer != rank_) sends_[peer]->send(0, kHeader + bytes);
    for (int peer = 0; peer < size; ++peer)
      if (peer != rank_) receives_[peer]->waitRecv();
    for (int peer = 0; peer < size; ++peer)
      if (peer != rank_) sends_[peer]->waitSend();
    for (int peer = 0; peer < size; ++peer) {
      std::uint64_t sent = bytes;
      if (peer != rank_) std::memcpy(&sent, theirs_[peer].data(), kHeader);
      if (sent != bytes)
        throw Disagreement("rank " + std::to_string(peer) + " sent " + std::to_string(sent) +
                                 " bytes where this rank sent " + std::to_string(bytes) +
                                 ": the ranks do not run the same collectives (different settings?)");
    }
    for (int r = 0; r < size; ++r) {  // in rank order on every rank
      const at::Tensor part =
          at::from_blob((r == rank_ ? mine_ : theirs_[r]).data() + kHeader, flat.sizes(), flat.options());
      if (r == 0)
        flat.copy_(part);
      else
        flat.add_(part);
    }
  }

 private:
  static constexpr int kSlot = 1;
  static constexpr std::size_t kHeader = sizeof(std::uint64_t);
  int rank_;
  std::shared_ptr<gloo::rendezvous::Context> context_;
  std::vector<char> mine_;
  std::vector<std::vector<char>> theirs_;
  std::vector<std::unique_ptr<gloo::transport::Buffer>> sends_, receives_;
};

class GlooWorld final : public World {
 public:
  // Every wait of joining is bounded by one deadline, dist.timeout from now: c10d 1.13's store client reads
  // without a timeout until its first wait(), and its wait for the workers gives up silently, so ILE pings the
  // store and keeps its own roll call (which also refuses a rank number taken twice).
  explicit GlooWorld(const WorldConfig& config) : World(config) {
    {
      const std::lock_guard lock(activity().mutex);
      activity().rank = config.rank;
      activity().size = config.world_size;
    }
    previous_terminate_ = std::set_terminate(exit_naming_the_collective);
    const std::string where = config.master_addr + ":" + std::to_string(config.master_port);
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(config.timeout_seconds);
    const auto remaining = [deadline] {
      return std::max<std::chrono::milliseconds>(
          std::chrono::seconds(1),
          std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now()));
    };
    std::string waiting = config.agent_store ? "a connection to the launcher's store (is it running?)"
                          : config.rank == 0 ? "its store to listen on " + where
                                             : "a connection to rank 0's store (is rank 0 started?)";
    try {
      // c10d counts whole seconds and gives up a retry (1 s) before its deadline.
      const auto joining = std::chrono::ceil<std::chrono::seconds>(remaining()) + std::chrono::seconds(1);
      if (config.rank == 0 && !config.agent_store) {
        c10d::TCPStoreOptions options;
        options.numWorkers = static_cast<std::size_t>(config.world_size);
        options.waitWorkers = false;
        options.timeout = joining;
        store_ = serve_store(config, options, "rank 0's");
      } else {
        store_ = store_client(config, joining);
      }
      waiting = "an answer from the store at " + where +
                " (something accepted the connection but does not answer as a c10d store)";
      store_->wait({}, remaining());
      if (store_->add("ile/rank/" + std::to_string(config.rank), 1) > 1)
        throw DuplicateRank("dist: rank " + std::to_string(config.rank) + " of " + std::to_string(config.world_size) +
                            " is already in the world at " + where +
                            ": another process was started with the same RANK; refusing to join as a second one");
      if (config.rank == 0) {
        roll_call(deadline, waiting);
        store_->set("ile/joined", std::vector<std::uint8_t>{1});
      } else {
        waiting = "rank 0 to see every rank join";
        store_->wait({"ile/joined"}, remaining());
      }
      waiting = "every rank's Gloo connection";
      store_->setTimeout(remaining());
      // Gloo keeps this timeout for every later collective too, so it is dist.timeout itself: every rank has
      // arrived by now, and only one that died since would make this wait longer than the deadline.
      auto gloo_options = c10d::ProcessGroupGloo::Options::create(std::chrono::seconds(config.timeout_seconds));
      // GLOO_SOCKET_IFNAME picks the interface, as in PyTorch; on one host the loopback one.
      if (const char* interface = std::getenv("GLOO_SOCKET_IFNAME"); interface != nullptr && *interface != '\0')
        gloo_options->devices.push_back(c10d::ProcessGroupGloo::createDeviceForInterface(interface));
      else if (is_loopback(config.master_addr))
        gloo_options->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1"));
      else
        gloo_options->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
      gloo_options->threads = 1;
      group_ = c10::make_intrusive<c10d::ProcessGroupGloo>(c10::make_intrusive<c10d::PrefixStore>("gloo", store_),
                                                           config.rank, config.world_size, gloo_options);
      direct_sums_ = std::make_unique<DirectSums>(c10::make_intrusive<c10d::PrefixStore>("gloo-direct", store_),
                                                  gloo_options->devices[0], config.rank, config.world_size,
                                                  std::chrono::seconds(config.timeout_seconds));
      store_->setTimeout(std::chrono::seconds(config.timeout_seconds));
      beat_store_ = store_client(config);
      beat_ = std::thread([this] { beat(); });
    } catch (const DuplicateRank&) {
      throw;
    } catch (const std::exception& e) {
      throw std::runtime_error("dist: rank " + std::to_string(config.rank) + " of " +
                               std::to_string(config.world_size) + " could not join the world at " + where +
                               " within " + std::to_string(config.timeout_seconds) + " s: waited for " + waiting +
                               ": " + error_text(e));
    }
  }

  ~GlooWorld() override {
    stop_ = true;
    if (beat_.joinable()) beat_.join();
    std::set_terminate(previous_terminate_);
  }
  GlooWorld(const GlooWorld&) = delete;
  GlooWorld& operator=(const GlooWorld&) = delete;

  int rank() const override { return config_.rank; }
  int size() const override { return config_.world_size; }

  int64_t heartbeats(int rank) const override { return store_->add(beat_key(rank), 0); }

  void all_reduce_sum(std::vector<at::Tensor>& tensors, const std::string& what) override {
    if (tensors.empty()) return;
    run("all_reduce of " + what, [&] {
      std::vector<at::Tensor> flat{tensors.size() == 1 && tensors[0].is_contiguous() ? tensors[0]
                                                                                     : flatten(tensors)};
      if (DirectSums::fits(flat[0]))
        direct_sums_->sum(flat[0]);
      else
        group_->allreduce(flat)->wait();
      if (!flat[0].is_same(tensors[0])) unflatten_into(flat[0], tensors);
    });
  }

  std::unique_ptr<PendingCollective> start_all_reduce_sum(at::Tensor flat, const std::string& what) override {
    const std::string collective = "all_reduce of " + what;
    if (DirectSums::fits(flat)) {  // small: done at once by this thread
      run(collective, [&] { direct_sums_->sum(flat); });
      return std::make_unique<Done>();
    }
    c10::intrusive_ptr<c10d::Work> work;
    run(collective, [&] {
      std::vector<at::Tensor> one{flat};
      work = group_->allreduce(one);
    });
    return std::make_unique<Started>(*this, collective, std::move(work));
  }

  void all_reduce_max(at::Tensor& tensor, const std::string& what) override {
    run("all_reduce (max) of " + what, [&] {
      std::vector<at::Tensor> one{tensor};
      c10d::AllreduceOptions options;
      options.reduceOp = c10d::ReduceOp::MAX;
      group_->allreduce(one, options)->wait();
    });
  }

  void broadcast_from_root(std::vector<at::Tensor>& tensors, const std::string& what) override {
    if (tensors.empty()) return;
    run("broadcast of " + what, [&] {
      std::vector<at::Tensor> flat{flatten(tensors)};
      group_->broadcast(flat)->wait();
      unflatten_into(flat[0], tensors);
    });
  }

  at::Tensor all_gather_rows(const at::Tensor& part, const std::vector<int64_t>& rows,
                             const std::string& what) override {
    at::Tensor gathered;
    run("all_gather of " + what, [&] {
      // Gloo gathers equal shapes: every part is padded to the longest.
      const int64_t longest = *std::max_element(rows.begin(), rows.end());
      std::vector<int64_t> shape = part.sizes().vec();
      shape[0] = longest;
      std::vector<at::Tensor> input{at::zeros(shape, part.options())};
      input[0].slice(0, 0, part.size(0)).copy_(part);
      std::vector<std::vector<at::Tensor>> output(1);
      for (int r = 0; r < size(); ++r) output[0].push_back(at::empty(shape, part.options()));
      group_->allgather(output, input)->wait();
      std::vector<at::Tensor> parts;
      for (int r = 0; r < size(); ++r) parts.push_back(output[0][r].slice(0, 0, rows[r]));
      gathered = at::cat(parts);
    });
    return gathered;
  }

  std::vector<std::string> all_gather_text(const std::string& key, const std::string& text) override {
    std::vector<std::string> texts;
    run("the exchange of " + key, [&] {
      store_->set(key + "/" + std::to_string(rank()), std::vector<std::uint8_t>(text.begin(), text.end()));
      for (int r = 0; r < size(); ++r) {
        const std::vector<std::uint8_t> bytes = store_->get(key + "/" + std::to_string(r));
        texts.emplace_back(bytes.begin(), bytes.end());
      }
    });
    return texts;
  }

 private:
  // A collective ProcessGroupGloo's thread runs: its failure is named as the blocking call's is.
  class Started final : public PendingCollective {
   public:
    Started(GlooWorld& world, std::string what, c10::intrusive_ptr<c10d::Work> work)
        : world_(world), what_(std::move(what)), work_(std::move(work)) {}
    void wait() override {
      world_.run(what_, [this] { work_->wait(); });
    }

   private:
    GlooWorld& world_;
    std::string what_;
    c10::intrusive_ptr<c10d::Work> work_;
  };

  template <typename Body>
  void run(const std::string& what, Body body) {
    Activity& a = activity();
    const auto doing = [&a](const std::string& collective) {
      const std::lock_guard lock(a.mutex);
      a.collective = collective;
    };
    doing(what);
    try {
      body();
      doing("");
    } catch (const Disagreement& e) {
      doing("");
      throw std::runtime_error("dist: " + what + " failed on rank " + std::to_string(rank()) + " of " +
                               std::to_string(size()) + ": " + e.what());
    } catch (const std::exception& e) {
      doing("");
      throw std::runtime_error("dist: " + what + " failed on rank " + std::to_string(rank()) + " of " +
                               std::to_string(size()) + ": " + stopped_peers() + ": " + error_text(e));
    }
  }

  // Rank 0 until every rank has taken its number, or the deadline: then it names the ranks still missing.
  void roll_call(std::chrono::steady_clock::time_point deadline, std::string& waiting) {
    for (;;) {
      std::string missing;
      for (int r = 1; r < size(); ++r)
        if (!store_->check({"ile/rank/" + std::to_string(r)})) missing += (missing.empty() ? "" : ", ") + std::to_string(r);
      if (missing.empty()) return;
      waiting = "rank(s) " + missing + " to join";
      if (std::chrono::steady_clock::now() >= deadline) throw std::runtime_error("they did not connect");
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }

  void beat() {
    try {
      while (!stop_) {
        beat_store_->add(beat_key(config_.rank), 1);
        constexpr auto kPoll = std::chrono::milliseconds(100);
        for (auto slept = std::chrono::milliseconds(0); slept < kBeat && !stop_; slept += kPoll)
          std::this_thread::sleep_for(kPoll);
      }
    } catch (const std::exception&) {
      // Rank 0 (the store) is gone: the next collective or store call fails and says so.
    }
  }

  // After a failed collective: which peers' heartbeats stay still for kSilence.
  std::string stopped_peers() const {
    try {
      std::vector<int64_t> before;
      for (int r = 0; r < size(); ++r) before.push_back(heartbeats(r));
      std::this_thread::sleep_for(kSilence);
      std::string stopped;
      for (int r = 0; r < size(); ++r)
        if (r != rank() && heartbeats(r) == before[r])
          stopped += (stopped.empty() ? "rank " : ", rank ") + std::to_string(r);
      if (stopped.empty())
        return "every peer's heartbeat goes on, so one hung past dist.timeout = " +
               std::to_string(config_.timeout_seconds) + " s or left the collective";
      return stopped + " stopped (no heartbeat for " + std::to_string(kSilence.count()) + " s: died or was stopped)";
    } catch (const std::exception&) {
      return std::string(config_.agent_store ? "the launcher's store" : "rank 0 is gone (its store") + " at " +
             config_.master_addr + ":" + std::to_string(config_.master_port) + " does not answer" +
             (config_.agent_store ? "" : ")");
    }
  }

  c10::intrusive_ptr<c10d::Store> store_;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group_;
  std::unique_ptr<DirectSums> direct_sums_;
  std::terminate_handler previous_terminate_ = nullptr;
  c10::intrusive_ptr<c10d::Store> beat_store_;
  std::atomic<bool> stop_{false};
  std::thread beat_;
};

}  // namespace

std::string error_text(const std::exception& e) {
  spdlog::debug("{}", e.what());
  if (const auto* error = dynamic_cast<const c10::Error*>(&e)) return error->what_without_backtrace();
  const std::string text = e.what();
  return text.substr(0, text.find('\n'));
}

WorldConfig from_environment(WorldConfig c) {
  c.world_size = environment_int("WORLD_SIZE", c.world_size, 1, 65536);
  c.rank = environment_int("RANK", c.rank, 0, 65535);
  if (const char* address = std::getenv("MASTER_ADDR"); address != nullptr && *address != '\0')
    c.master_addr = address;
  c.master_port = environment_int("MASTER_PORT", c.master_port, 1, 65535);
  if (const char* agent = std::getenv("TORCHELASTIC_USE_AGENT_STORE"); agent != nullptr)
    c.agent_store = std::string(agent) == "True";
  c.attempt = environment_int("TORCHELASTIC_RESTART_COUNT", c.attempt, 0, 1 << 20);
  return c;
}

int free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t length = sizeof(address);
  const bool bound = fd >= 0 && ::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0 &&
                     ::getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length) == 0;
  const int error = errno;
  if (fd >= 0) ::close(fd);
  if (!bound) throw std::runtime_error(std::string("dist: no free port on 127.0.0.1: ") + std::strerror(error));
  return ntohs(address.sin_port);
}

std::pair<int64_t, int64_t> shard(int64_t count, int rank, int size) {
  const int64_t base = count / size, extra = count % size;
  const int64_t begin = rank * base + std::min<int64_t>(rank, extra);
  return {begin, begin + base + (rank < extra ? 1 : 0)};
}

World& alone() {
  static SoloWorld world;  // stateless: every collective is the identity
  return world;
}

std::unique_ptr<World> connect(const WorldConfig& config) {
  if (config.world_size < 1 || config.rank < 0 || config.rank >= config.world_size)
    throw std::invalid_argument("dist: rank " + std::to_string(config.rank) + " is not in a world of " +
                                std::to_string(config.world_size));
  if (config.world_size == 1) return std::make_unique<SoloWorld>();
  return std::make_unique<GlooWorld>(config);
}

at::Tensor all_gather_shards(World& world, const at::Tensor& part, int64_t count, const std::string& what) {
  std::vector<int64_t> rows;
  for (int r = 0; r < world.size(); ++r) {
    const auto [first, last] = shard(count, r, world.size());
    rows.push_back(last - first);
  }
  return world.all_gather_rows(part, rows, what);
}

GradientReducer::GradientReducer(World& world, const std::vector<at::Tensor>& parameters, bool overlap)
    : world_(world) {
  if (world.size() == 1) return;
  int64_t bytes = 0;
  for (auto p = parameters.rbegin(); p != parameters.rend(); ++p) {
    if (!p->requires_grad()) continue;
    const int64_t cap = buckets_.size() <= 1 ? kFirstBucketBytes : kGradientBucketBytes;
    if (buckets_.empty() || bytes >= cap) {
      buckets_.emplace_back();
      bytes = 0;
    }
    Bucket& bucket = buckets_.back();
    bucket.offsets.push_back(bucket.parameters.empty() ? 0 : bucket.offsets.back() + bucket.parameters.back().numel());
    bucket.parameters.push_back(*p);
    bytes += p->numel() * static_cast<int64_t>(p->element_size());
  }
  for (std::size_t b = 0; b < buckets_.size(); ++b) {
    Bucket& bucket = buckets_[b];
    bucket.flat = at::empty({bucket.offsets.back() + bucket.parameters.back().numel()}, bucket.parameters[0].options()
                                                                                            .requires_grad(false));
    bucket.has.assign(bucket.parameters.size(), false);
    if (!overlap) continue;
    // CPU backward runs the hooks on the thread that called it, one at a time.
    for (std::size_t i = 0; i < bucket.parameters.size(); ++i)
      hooks_.emplace_back(bucket.parameters[i],
                          bucket.parameters[i].register_hook([this, b, i](const at::Tensor& gradient) {
                            arrive(b, i, gradient);
                          }));
  }
}

// What is still in flight after a failed step is not waited for: each failed wait would look for stopped peers
// again (3 s each). Gloo's work holds its own reference to the bucket it writes into.
GradientReducer::~GradientReducer() {
  for (auto& [parameter, hook] : hooks_) parameter.remove_hook(hook);
}

at::Tensor GradientReducer::slice(const Bucket& bucket, std::size_t index) {
  const at::Tensor& parameter = bucket.parameters[index];
  return bucket.flat.slice(0, bucket.offsets[index], bucket.offsets[index] + parameter.numel()).view(parameter.sizes());
}

void GradientReducer::arrive(std::size_t b, std::size_t index, const at::Tensor& gradient) {
  Bucket& bucket = buckets_[b];
  if (bucket.has[index]) {  // a second backward through the graph before finish(): its gradients add up
    if (bucket.pending)
      throw std::logic_error("GradientReducer: a second gradient of a parameter whose bucket is being summed: call "
                             "finish() after each backward");
    slice(bucket, index).add_(gradient);
    return;
  }
  slice(bucket, index).copy_(gradient);
  bucket.has[index] = true;
  if (++bucket.arrived < bucket.parameters.size()) return;
  while (next_ < buckets_.size() && buckets_[next_].arrived == buckets_[next_].parameters.size()) {
    start(buckets_[next_]);
    ++next_;  // only once started: a start that threw is tried again by finish()
    ++started_during_backward_;
  }
}

void GradientReducer::start(Bucket& bucket) {
  bucket.pending = world_.start_all_reduce_sum(bucket.flat, "gradients");
}

double GradientReducer::finish() {
  const auto begin = std::chrono::steady_clock::now();
  for (; next_ < buckets_.size(); ++next_) {
    Bucket& bucket = buckets_[next_];
    for (std::size_t i = 0; i < bucket.parameters.size(); ++i) {
      if (bucket.has[i]) continue;
      const at::Tensor& gradient = bucket.parameters[i].grad();
      if (gradient.defined())
        slice(bucket, i).copy_(gradient);
      else
        slice(bucket, i).zero_();
    }
    start(bucket);
  }
  for (Bucket& bucket : buckets_) {
    const std::unique_ptr<PendingCollective> pending = std::move(bucket.pending);
    pending->wait();
    for (std::size_t i = 0; i < bucket.parameters.size(); ++i) {
      at::Tensor& gradient = bucket.parameters[i].mutable_grad();
      if (gradient.defined())
        gradient.copy_(slice(bucket, i));
      else
        gradient = slice(bucket, i).clone();
    }
    bucket.has.assign(bucket.parameters.size(), false);
    bucket.arrived = 0;
  }
  next_ = 0;
  last_started_during_backward_ = started_during_backward_;
  started_during_backward_ = 0;
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - begin).count();
}

}  // namespace ile::dist
