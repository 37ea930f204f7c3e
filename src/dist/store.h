#pragma once
#include "ile/dist/world.h"

#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <chrono>
#include <string>

// The c10d stores a world meets through: rank 0's (a process's own), or the launcher's (torchrun's agent store).
namespace ile::dist {

bool is_loopback(const std::string& address);

// A c10d store server at config.master_addr:master_port (and its client), listening only on master_addr's own
// address where this host has it; otherwise on every interface, with a warning naming `whose` store. Throws what
// c10d throws when the port is taken.
c10::intrusive_ptr<c10d::TCPStore> serve_store(const WorldConfig& config, c10d::TCPStoreOptions options,
                                               const std::string& whose);

// A client of the world's store, for a thread or a queue of its own (c10d's store client is not shared here):
// rank 0's, or with config.agent_store the launcher's, below this attempt's prefix /worker/attempt_<N> (as
// torchrun's workers), so that a restarted world never reads what an earlier attempt left.
c10::intrusive_ptr<c10d::Store> store_client(const WorldConfig& config,
                                             std::chrono::milliseconds timeout = std::chrono::milliseconds(0));

}  // namespace ile::dist
