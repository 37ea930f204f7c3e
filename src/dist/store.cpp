#include "store.h"

#include "ile/dist/agent_store.h"

#include <torch/csrc/distributed/c10d/PrefixStore.hpp>

#include <spdlog/spdlog.h>

#include <arpa/inet.h>
#include <dlfcn.h>
#include <netdb.h>
#include <netinet/in.h>
#include <sys/socket.h>

#include <cerrno>
#include <cstring>
#include <optional>
#include <stdexcept>

namespace ile::dist {

namespace {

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

}  // namespace

bool is_loopback(const std::string& address) {
  return address == "localhost" || address.rfind("127.", 0) == 0 || address == "::1";
}

c10::intrusive_ptr<c10d::TCPStore> serve_store(const WorldConfig& config, c10d::TCPStoreOptions options,
                                               const std::string& whose) {
  options.isServer = true;
  options.port = static_cast<std::uint16_t>(config.master_port);
  const ListenOnlyOn only(config.master_addr);
  auto store = c10::make_intrusive<c10d::TCPStore>(config.master_addr, options);
  if (only.widened())
    spdlog::warn("dist: {} store listens on every interface, since master_addr {} is not an address of this host or "
                 "is a name it resolves to loopback (which other hosts would not reach); the store has no "
                 "authentication: keep the ranks on a network you trust",
                 whose, config.master_addr);
  return store;
}

c10::intrusive_ptr<c10d::Store> store_client(const WorldConfig& config, std::chrono::milliseconds timeout) {
  c10d::TCPStoreOptions options;
  options.port = static_cast<std::uint16_t>(config.master_port);
  options.isServer = false;
  options.waitWorkers = false;
  options.timeout = timeout.count() > 0 ? timeout : std::chrono::seconds(config.timeout_seconds);
  auto client = c10::make_intrusive<c10d::TCPStore>(config.master_addr, options);
  if (!config.agent_store) return client;
  return c10::make_intrusive<c10d::PrefixStore>("/worker/attempt_" + std::to_string(config.attempt), client);
}

struct AgentStore::Impl {
  WorldConfig config;
  c10::intrusive_ptr<c10d::TCPStore> store;
};

AgentStore::AgentStore(const WorldConfig& config, bool serve) : impl_(std::make_unique<Impl>()) {
  impl_->config = config;
  try {
    if (serve) {
      c10d::TCPStoreOptions options;
      options.waitWorkers = false;
      options.timeout = std::chrono::seconds(config.timeout_seconds);
      impl_->store = serve_store(config, options, "the launcher's");
    } else {
      WorldConfig client = config;
      client.agent_store = false;  // the launchers' own keys, outside any attempt's prefix
      impl_->store = c10::static_intrusive_pointer_cast<c10d::TCPStore>(store_client(client));
    }
  } catch (const std::exception& e) {
    throw std::runtime_error("launch: " + std::string(serve ? "cannot serve" : "cannot reach") +
                             " the launchers' store at " + address() + ": " + error_text(e));
  }
}

AgentStore::~AgentStore() = default;

int64_t AgentStore::add(const std::string& key, int64_t amount) { return impl_->store->add(key, amount); }

void AgentStore::set(const std::string& key, const std::string& value) {
  impl_->store->set(key, std::vector<std::uint8_t>(value.begin(), value.end()));
}

std::optional<std::string> AgentStore::get(const std::string& key) {
  if (!impl_->store->check({key})) return std::nullopt;
  const std::vector<std::uint8_t> bytes = impl_->store->get(key);
  return std::string(bytes.begin(), bytes.end());
}

std::string AgentStore::wait_get(const std::string& key, std::chrono::seconds timeout) {
  try {
    impl_->store->wait({key}, timeout);
  } catch (const std::exception& e) {
    throw std::runtime_error("launch: no " + key + " in the launchers' store at " + address() + " within " +
                             std::to_string(timeout.count()) + " s: " + error_text(e));
  }
  return *get(key);
}

std::string AgentStore::address() const {
  return impl_->config.master_addr + ":" + std::to_string(impl_->config.master_port);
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
