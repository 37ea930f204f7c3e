#include "distributed.h"
#include "experiment.h"

#include "ile/dist/world.h"

#include <spdlog/spdlog.h>

namespace ile::cli {

void add_dist_options(CLI::App& command, experiment::ExperimentSpec& spec) {
  add_key_options(command, spec, KeySections::dist);
}

experiment::JoinedWorlds join_world(const CLI::App& command, const experiment::ExperimentSpec& spec) {
  const dist::WorldConfig& flags = spec.dist.world;
  dist::WorldConfig world = dist::from_environment(flags);
  // A flag given on the command line wins over the environment.
  if (command.get_option("--dist.world_size")->count() > 0) world.world_size = flags.world_size;
  if (command.get_option("--dist.rank")->count() > 0) world.rank = flags.rank;
  if (command.get_option("--dist.master_addr")->count() > 0) world.master_addr = flags.master_addr;
  if (command.get_option("--dist.master_port")->count() > 0) world.master_port = flags.master_port;
  experiment::JoinedWorlds joined = experiment::join_world(spec, world);
  if (world.world_size == 1) return joined;
  // Of one experiment run together, rank 0 tells the story; jobs are each rank's own.
  if (!joined.data->is_root()) spdlog::set_level(spdlog::level::warn);
  spdlog::info("rank 0 of {}: all ranks joined with the same config", world.world_size);
  return joined;
}

}  // namespace ile::cli
