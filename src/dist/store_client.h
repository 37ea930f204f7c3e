#pragma once
#include "ile/dist/world.h"

#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <chrono>

namespace ile::dist {

// A client of rank 0's store, for a thread or a queue of its own: c10d's store client is not shared here.
inline c10::intrusive_ptr<c10d::TCPStore> store_client(const WorldConfig& config) {
  c10d::TCPStoreOptions options;
  options.port = static_cast<std::uint16_t>(config.master_port);
  options.isServer = false;
  options.waitWorkers = false;
  options.timeout = std::chrono::seconds(config.timeout_seconds);
  return c10::make_intrusive<c10d::TCPStore>(config.master_addr, options);
}

}  // namespace ile::dist
