#pragma once
#include <CLI/CLI.hpp>

namespace ile::ros {

// `ile data bag` (librosbag): registered under `ile data` when ile is built with ROS.
void add_bag_command(CLI::App& data);

}  // namespace ile::ros
