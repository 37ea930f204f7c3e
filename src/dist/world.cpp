#include "ile/dist/world.h"

#include "store_client.h"

#include <ATen/ATen.h>
#include <torch/csrc/autograd/custom_function.h>
#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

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
#include <cstdlib>
#include <cstring>
#include <limits>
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

class SoloWorld final : public World {
 public:
  SoloWorld() : World(WorldConfig{}) {}
  int rank() const override { return 0; }
  int size() const override { return 1; }
  void all_reduce_sum(std::vector<at::Tensor>&, const std::string&) override {}
  void all_reduce_max(at::Tensor&, const std::string&) override {}
  void broadcast_from_root(std::vector<at::Tensor>&, const std::string&) override {}
  at::Tensor all_gather_rows(const at::Tensor& part, const std::vector<int64_t>&, const std::string&) override {
    return part;
  }
  std::vector<std::string> all_gather_text(const std::string&, const std::string& text) override { return {text}; }
  int64_t heartbeats(int) const override { return 0; }
};

constexpr auto kBeat = std::chrono::seconds(1);
// Long enough for a live rank to beat twice even on a loaded machine.
constexpr auto kSilence = std::chrono::seconds(3);

std::string beat_key(int rank) { return "beat/" + std::to_string(rank); }

bool is_loopback(const std::string& address) {
  return address == "localhost" || address.rfind("127.", 0) == 0 || address == "::1";
}

struct DuplicateRank : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// While it lives, a wildcard address that this thread binds (as c10d's TCPStore server does: `[::]`, dual stack)
// is replaced by `address`'s own, so that the store listens only where the world meets (127.0.0.1 for a world on
// one host). c10d 1.13 offers no listen address: ILE's bind() below stands in front of the C library's. Where
// `address` is not this host's (a NAT or service address), or a host name that this host resolves to loopback
// (Debian's 127.0.1.1) while the others reach it by the network, the store has to listen on every interface: the
// caller warns.
thread_local std::optional<sockaddr_storage> listen_address;
thread_local bool listen_widened = false;  // the address could not be bound: the wildcard was

class ListenOnlyOn {
 public:
  explicit ListenOnlyOn(const std::string& address) {
    listen_widened = false;
    if (address.empty()) return;
    // IPv4 first, as the ranks' clients and Gloo reach "localhost" on 127.0.0.1.
    addrinfo hints{};
    hints.ai_family = AF_INET;
    hints.ai_socktype = SOCK_STREAM;
    addrinfo* found = nullptr;
    if (::getaddrinfo(address.c_str(), nullptr, &hints, &found) != 0) {
      hints.ai_family = AF_UNSPEC;
      if (const int error = ::getaddrinfo(address.c_str(), nullptr, &hints, &found); error != 0)
        throw std::runtime_error("master_addr " + address + " does not resolve: " + ::gai_strerror(error));
    }
    sockaddr_storage chosen{};
    std::memcpy(&chosen, found->ai_addr, found->ai_addrlen);
    ::freeaddrinfo(found);
    const bool resolves_to_loopback =
        chosen.ss_family == AF_INET
            ? (ntohl(reinterpret_cast<const sockaddr_in*>(&chosen)->sin_addr.s_addr) >> 24) == 127
            : IN6_IS_ADDR_LOOPBACK(&reinterpret_cast<const sockaddr_in6*>(&chosen)->sin6_addr);
    if (resolves_to_loopback && !is_loopback(address)) {
      listen_widened = true;
      return;
    }
    listen_address = chosen;
  }
  ~ListenOnlyOn() { listen_address.reset(); }
  ListenOnlyOn(const ListenOnlyOn&) = delete;
  ListenOnlyOn& operator=(const ListenOnlyOn&) = delete;
  // Whether the store had to listen on every interface.
  bool widened() const { return listen_widened; }
};

class GlooWorld final : public World {
 public:
  // Every wait of joining is bounded by one deadline, dist.timeout from now: c10d 1.13's store client reads
  // without a timeout until its first wait(), and its wait for the workers gives up silently, so ILE pings the
  // store and keeps its own roll call (which also refuses a rank number taken twice).
  explicit GlooWorld(const WorldConfig& config) : World(config) {
    const std::string where = config.master_addr + ":" + std::to_string(config.master_port);
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(config.timeout_seconds);
    const auto remaining = [deadline] {
      return std::max<std::chrono::milliseconds>(
          std::chrono::seconds(1),
          std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now()));
    };
    std::string waiting = config.rank == 0 ? "its store to listen on " + where
                                           : "a connection to rank 0's store (is rank 0 started?)";
    try {
      c10d::TCPStoreOptions options;
      options.port = static_cast<std::uint16_t>(config.master_port);
      options.isServer = config.rank == 0;
      options.numWorkers = static_cast<std::size_t>(config.world_size);
      options.waitWorkers = false;
      // c10d counts whole seconds and gives up a retry (1 s) before its deadline.
      options.timeout = std::chrono::ceil<std::chrono::seconds>(remaining()) + std::chrono::seconds(1);
      {
        const ListenOnlyOn only(config.rank == 0 ? config.master_addr : std::string());
        store_ = c10::make_intrusive<c10d::TCPStore>(config.master_addr, options);
        if (only.widened())
          spdlog::warn("dist: rank 0's store listens on every interface, since master_addr {} is not an address of "
                       "this host or is a name it resolves to loopback (which other hosts would not reach); the "
                       "store has no authentication: keep the ranks on a network you trust",
                       config.master_addr);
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
      group_->allreduce(flat)->wait();
      if (!flat[0].is_same(tensors[0])) unflatten_into(flat[0], tensors);
    });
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
  template <typename Body>
  void run(const std::string& what, Body body) {
    try {
      body();
    } catch (const std::exception& e) {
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
      return "rank 0 is gone (its store at " + config_.master_addr + ":" + std::to_string(config_.master_port) +
             " does not answer)";
    }
  }

  c10::intrusive_ptr<c10d::TCPStore> store_;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group_;
  c10::intrusive_ptr<c10d::TCPStore> beat_store_;
  std::atomic<bool> stop_{false};
  std::thread beat_;
};

struct DifferentiableSum : torch::autograd::Function<DifferentiableSum> {
  static at::Tensor forward(torch::autograd::AutogradContext* context, const at::Tensor& local, World* world,
                            const std::string& what) {
    context->saved_data["world"] = reinterpret_cast<int64_t>(world);
    context->saved_data["what"] = what;
    std::vector<at::Tensor> sum{local.contiguous().clone()};
    world->all_reduce_sum(sum, what);
    return sum[0];
  }
  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* context,
                                                 torch::autograd::variable_list gradients) {
    auto* world = reinterpret_cast<World*>(context->saved_data["world"].toInt());
    std::vector<at::Tensor> sum{gradients[0].contiguous().clone()};
    world->all_reduce_sum(sum, "the gradients of " + context->saved_data["what"].toStringRef());
    return {sum[0], at::Tensor(), at::Tensor()};
  }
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

at::Tensor differentiable_sum(World& world, const at::Tensor& local, const std::string& what) {
  return DifferentiableSum::apply(local, &world, what);
}

at::Tensor all_gather_shards(World& world, const at::Tensor& part, int64_t count, const std::string& what) {
  std::vector<int64_t> rows;
  for (int r = 0; r < world.size(); ++r) {
    const auto [first, last] = shard(count, r, world.size());
    rows.push_back(last - first);
  }
  return world.all_gather_rows(part, rows, what);
}

void all_reduce_gradients(World& world, const std::vector<at::Tensor>& parameters) {
  if (world.size() == 1) return;
  constexpr int64_t kBucketBytes = 25 << 20;
  std::vector<at::Tensor> bucket;
  int64_t bytes = 0;
  const auto reduce = [&] {
    world.all_reduce_sum(bucket, "gradients");
    bucket.clear();
    bytes = 0;
  };
  for (at::Tensor parameter : parameters) {
    if (!parameter.requires_grad()) continue;
    at::Tensor& grad = parameter.mutable_grad();
    if (!grad.defined()) grad = at::zeros_like(parameter);
    bucket.push_back(grad);
    bytes += grad.numel() * static_cast<int64_t>(grad.element_size());
    if (bytes >= kBucketBytes) reduce();
  }
  if (!bucket.empty()) reduce();
}

}  // namespace ile::dist

// The C library's bind(), except for the wildcard address while a ListenOnlyOn lives on this thread. A dual-stack
// IPv6 wildcard becomes the IPv4-mapped form of an IPv4 address, which still takes IPv4 connections.
extern "C" int bind(int fd, const sockaddr* address, socklen_t length) {
  using Bind = int (*)(int, const sockaddr*, socklen_t);
  static const auto real = reinterpret_cast<Bind>(::dlsym(RTLD_NEXT, "bind"));
  if (real == nullptr) {
    errno = ENOSYS;
    return -1;
  }
  const std::optional<sockaddr_storage>& only = ile::dist::listen_address;
  if (!only || address == nullptr) return real(fd, address, length);
  // The rewritten address, or the wildcard after all where this host cannot bind it (not one of its addresses).
  const auto bind_instead = [&](const sockaddr* rewritten, socklen_t rewritten_length) {
    const int bound = real(fd, rewritten, rewritten_length);
    if (bound == 0 || errno != EADDRNOTAVAIL) return bound;
    ile::dist::listen_widened = true;
    return real(fd, address, length);
  };
  if (address->sa_family == AF_INET6 && length >= sizeof(sockaddr_in6)) {
    sockaddr_in6 rewritten;
    std::memcpy(&rewritten, address, sizeof rewritten);
    if (!IN6_IS_ADDR_UNSPECIFIED(&rewritten.sin6_addr)) return real(fd, address, length);
    if (only->ss_family == AF_INET6) {
      rewritten.sin6_addr = reinterpret_cast<const sockaddr_in6*>(&*only)->sin6_addr;
      rewritten.sin6_scope_id = reinterpret_cast<const sockaddr_in6*>(&*only)->sin6_scope_id;  // fe80::...%eth0
    } else {
      const in_addr v4 = reinterpret_cast<const sockaddr_in*>(&*only)->sin_addr;
      std::memset(&rewritten.sin6_addr, 0, sizeof rewritten.sin6_addr);
      rewritten.sin6_addr.s6_addr[10] = rewritten.sin6_addr.s6_addr[11] = 0xff;
      std::memcpy(&rewritten.sin6_addr.s6_addr[12], &v4, sizeof v4);
    }
    return bind_instead(reinterpret_cast<const sockaddr*>(&rewritten), sizeof rewritten);
  }
  if (address->sa_family == AF_INET && length >= sizeof(sockaddr_in)) {
    sockaddr_in rewritten;
    std::memcpy(&rewritten, address, sizeof rewritten);
    if (rewritten.sin_addr.s_addr != htonl(INADDR_ANY)) return real(fd, address, length);
    if (only->ss_family != AF_INET) {
      errno = EADDRNOTAVAIL;  // an IPv6 master_addr: the IPv4 wildcard would listen beyond it
      return -1;
    }
    rewritten.sin_addr = reinterpret_cast<const sockaddr_in*>(&*only)->sin_addr;
    return bind_instead(reinterpret_cast<const sockaddr*>(&rewritten), sizeof rewritten);
  }
  return real(fd, address, length);
}
