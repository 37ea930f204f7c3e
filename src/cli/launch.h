#pragma once
#include <string>
#include <vector>

// `ile launch`, torchrun's role: a supervisor that starts the ranks of a command on this host and restarts the
// whole world when one fails, within --max-restarts.
namespace ile::cli {

struct LaunchOptions {
  int nproc = 1;
  int nnodes = 1;
  int node_rank = 0;
  std::string master_addr = "127.0.0.1";
  int master_port = 0;  // 0: a free port of this host (one host only)
  int threads_per_rank = 0;
  int grace_seconds = 10;
  int max_restarts = 0;
  int timeout_seconds = 120;  // launchers wait this long for each other (host 0's store, a restart's verdict)
};

// Runs `command` as o.nproc ranks of this host until they end; returns the exit status for the launcher. Throws
// CLI::ValidationError for bad options, std::runtime_error when the launchers' store fails.
int launch(const LaunchOptions& o, const std::vector<std::string>& command);

}  // namespace ile::cli
