#pragma once
#include "ile/dist/world.h"

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>

namespace ile::dist {

// The launchers' store (torchrun's agent store): host 0's `ile launch` serves it at master_addr:master_port for as
// long as it lives, listening only there; the other hosts' launchers connect to it, and so does every rank
// (TORCHELASTIC_USE_AGENT_STORE=True), each attempt below its own prefix. The launchers agree on restarts
// through it, and it outlives any rank, so a dead rank 0 takes no store with it.
class AgentStore {
 public:
  // Serves (`serve`) or connects, within config.timeout_seconds; throws std::runtime_error naming the address.
  AgentStore(const WorldConfig& config, bool serve);
  ~AgentStore();
  AgentStore(const AgentStore&) = delete;
  AgentStore& operator=(const AgentStore&) = delete;

  int64_t add(const std::string& key, int64_t amount);
  void set(const std::string& key, const std::string& value);
  // The value of `key`, or nullopt while none is set.
  std::optional<std::string> get(const std::string& key);
  // The value of `key` once set; throws std::runtime_error after `timeout`.
  std::string wait_get(const std::string& key, std::chrono::seconds timeout);
  // "master_addr:master_port".
  std::string address() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace ile::dist
