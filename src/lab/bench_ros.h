#pragma once
#include <CLI/CLI.hpp>

namespace ile::lab {

// `ile bench ros`: registered under `ile bench` when ile is built with ROS.
void add_ros_benchmark(CLI::App& bench);

}  // namespace ile::lab
