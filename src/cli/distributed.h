#pragma once
#include "ile/dist/world.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json_fwd.hpp>

// How a command joins a world of ranks (ile run, ile bench core50) and how `ile launch` starts one.
namespace ile::cli {

// --dist.world_size, --dist.rank, --dist.master_addr, --dist.master_port, --dist.timeout, --dist.sync_batchnorm.
void add_dist_options(CLI::App& command, dist::WorldConfig& world);

// Joins the world that the --dist.* flags describe, each unset one taken from torchrun's environment
// (WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT) where set. Then every rank's `config` is compared with rank 0's:
// a rank that would compute something else is refused on every rank, naming the rank and the differing keys.
// Ranks other than 0 log warnings and errors only. A world of one joins nothing.
void join_world(const CLI::App& command, const dist::WorldConfig& flags, const nlohmann::json& config);

void add_launch_command(CLI::App& app);

}  // namespace ile::cli
