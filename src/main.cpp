#include "cli/commands.h"
#include "cli/options.h"

#include "ile/experiment/spec_error.h"
#include "ile/lab/commands.h"
#include "ile/runtime/process.h"
#ifdef ILE_WITH_ROS
#include "lab/bench_ros.h"
#include "ros/bag_command.h"
#endif

#include <spdlog/cfg/env.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <exception>

namespace {

// Runs before every shared library's constructor, so before libgomp reads its environment.
void before_the_libraries(int, char** argv, char** envp) { ile::runtime::bound_openmp_spinning(argv, envp); }
__attribute__((section(".preinit_array"), used)) void (*const kBeforeTheLibraries)(int, char**, char**) =
    before_the_libraries;

}  // namespace

int main(int argc, char** argv) {
  ile::runtime::configure_process();
  // Logs and errors go to stderr, so that stdout carries only results (classify's CSV, bench figures).
  spdlog::set_default_logger(spdlog::stderr_color_mt("ile"));
  // SPDLOG_LEVEL=debug also logs the start of each phase of each step.
  spdlog::cfg::load_env_levels();
  CLI::App app{"ILE: incrementally learned embeddings, continual object learning on CPUs", "ile"};
  app.set_version_flag("--version", std::string("ile ") + ILE_VERSION);
  app.require_subcommand(1);
  ile::cli::add_config_option(app);
  ile::cli::add_run_command(app);
  ile::cli::add_ablate_command(app);
  ile::cli::add_forgetting_command(app);
  ile::cli::add_report_command(app);
  ile::cli::add_info_command(app);
  ile::cli::add_export_commands(app);
  ile::cli::add_data_command(app);
  ile::cli::add_vocab_command(app);
  ile::cli::add_weights_command(app);
  ile::cli::add_embed_command(app);
  ile::cli::add_launch_command(app);
  ile::lab::add_bench_command(app);
  ile::lab::add_synth_core50_command(*app.get_subcommand("data"));
#ifdef ILE_WITH_ROS
  ile::ros::add_bag_command(*app.get_subcommand("data"));
  ile::lab::add_ros_benchmark(*app.get_subcommand("bench"));
#endif
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const ile::experiment::SpecError& e) {  // a config key, named as its flag
    return app.exit(CLI::ValidationError("--" + e.key(), e.reason()));
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    return 1;
  }
  return 0;
}
