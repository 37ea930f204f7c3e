#pragma once
#include "ile/experiment/spec.h"

#include <CLI/CLI.hpp>

#include <memory>

// How a command joins a world of ranks (ile run, ablate, bench core50, bench mhri) and how `ile launch` starts one.
namespace ile::cli {

// --dist.world_size, --dist.rank, --dist.master_addr, --dist.master_port, --dist.timeout, --dist.sync_batchnorm
// and --dist.mode.
void add_dist_options(CLI::App& command, experiment::ExperimentSpec& spec);

// Checks `spec` (experiment::validate), then joins the world that its dist section (the --dist.* flags)
// describes, each unset flag taken from torchrun's environment (WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT)
// where set. Then every rank's spec is compared with rank 0's:
// a rank that would compute something else is refused on every rank, naming the rank and the differing keys.
// In data mode ranks other than 0 log warnings and errors only. A world of one joins nothing.
// Returns the world that the command's jobs are shared in (a dist::JobQueue's): in jobs mode the joined one,
// while the process's dist::world() stays a world of one; in data mode a world of one (every rank runs every
// job), the joined world being the process's.
std::unique_ptr<dist::World> join_world(const CLI::App& command, const experiment::ExperimentSpec& spec);

void add_launch_command(CLI::App& app);

}  // namespace ile::cli
