#pragma once
#include "ile/experiment/runner.h"
#include "ile/experiment/spec.h"

#include <CLI/CLI.hpp>

#include <memory>

// How a command joins a world of ranks (ile run, ablate, forgetting, bench core50, bench mhri).
namespace ile::cli {

// --dist.world_size, --dist.rank, --dist.master_addr, --dist.master_port, --dist.timeout and --dist.mode.
void add_dist_options(CLI::App& command, experiment::ExperimentSpec& spec);

// experiment::join_world with the world of the --dist.* flags, each unset flag taken from torchrun's environment
// (WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT) where set. In data mode ranks other than 0 then log warnings and
// errors only.
experiment::JoinedWorlds join_world(const CLI::App& command, const experiment::ExperimentSpec& spec);

}  // namespace ile::cli
