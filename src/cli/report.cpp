#include "commands.h"
#include "options.h"

#include "ile/experiment/spec.h"
#include "ile/io/atomic_file.h"
#include "ile/io/output.h"
#include "ile/io/report.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <fstream>
#include <memory>
#include <set>

// `ile report DIR...`: earlier runs side by side, seeds of one config as one row with its std.
namespace ile::cli {

namespace {

namespace fs = std::filesystem;

struct ReportOptions {
  std::vector<fs::path> runs;
  fs::path out = "runs/report";
  bool force = false;
};

// A DIR is a run (it holds results.json) or a folder of runs, such as an ablation's output.dir: every
// results.json below it, in path order.
std::vector<fs::path> results_files(const fs::path& dir) {
  if (!fs::is_directory(dir)) throw std::runtime_error(dir.string() + ": not a folder of runs");
  if (fs::is_regular_file(dir / "results.json")) return {dir / "results.json"};
  std::vector<fs::path> found;
  for (const fs::directory_entry& entry : fs::recursive_directory_iterator(dir))
    if (entry.path().filename() == "results.json" && entry.is_regular_file()) found.push_back(entry.path());
  std::sort(found.begin(), found.end());
  if (found.empty()) throw std::runtime_error(dir.string() + ": no results.json in it or below it (no finished run)");
  return found;
}

// What `ile report` writes: report.md opens with its "# report:" title.
bool is_report_folder(const fs::path& folder) {
  std::ifstream in(folder / "report.md");
  std::string first;
  return std::getline(in, first) && first.rfind("# report:", 0) == 0;
}

// Whether `inner` is `outer` or lies below it.
bool is_within(const fs::path& inner, const fs::path& outer) {
  const fs::path a = fs::weakly_canonical(inner), b = fs::weakly_canonical(outer);
  const auto mismatch = std::mismatch(b.begin(), b.end(), a.begin(), a.end());
  return mismatch.first == b.end();
}

void report(const ReportOptions& o) {
  for (const fs::path& dir : o.runs)
    if (is_within(dir, o.out) || is_within(o.out, dir))
      throw CLI::ValidationError("--out", o.out.string() + " overlaps the runs folder " + dir.string() +
                                              ": writing the report there would replace the runs it reads");
  io::StagedOutput out(o.out,
                       {"a report folder", true, is_report_folder,
                        [](const fs::path&) { return std::vector<std::string>{"report.md", "report.csv", "report.png"}; }},
                       o.force);
  std::vector<std::pair<std::string, nlohmann::json>> runs;
  std::set<fs::path> seen;  // a results.json below two of the DIRs given counts once
  for (const fs::path& dir : o.runs)
    for (const fs::path& file : results_files(dir)) {
      if (!seen.insert(fs::weakly_canonical(file)).second) continue;
      nlohmann::json results = io::read_json_file(file);
      try {
        io::run_summary(results);  // checks the keys the report reads, naming the file
      } catch (const std::exception& e) {
        throw std::runtime_error(file.string() + ": " + e.what());
      }
      if (!results.contains("config") || !results["config"].is_object())
        throw std::runtime_error(file.string() + ": results.json has no config object");
      runs.emplace_back(file.parent_path().lexically_normal().string(), std::move(results));
    }
  const std::vector<io::ComparedRun> rows =
      io::group_by_config(runs, [](const nlohmann::json& first, const nlohmann::json& other) {
        return experiment::config_differences(first, other, experiment::Compared::beyond_seeds).empty();
      });
  const std::string title =
      "report: " + std::to_string(runs.size()) + " run(s) in " + std::to_string(rows.size()) + " row(s)";
  io::write_comparison(out.path(), "report", rows, title, "report.png", "");
  out.commit();
  spdlog::info("{}; wrote {}", title, (o.out / "report.md").string());
}

}  // namespace

void add_report_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "report", "set finished runs side by side: report.md, report.csv and report.png (accuracy per step, ± std "
                "bands for runs whose configs differ only in their seeds)");
  auto o = std::make_shared<ReportOptions>();
  command->add_option("runs", o->runs, "run folders (holding results.json) or folders of runs (an ablation's output)")
      ->required();
  command->add_option("--out", o->out, "report folder")->capture_default_str();
  add_force_flag(*command, o->force);
  command->callback([o] { report(*o); });
}

}  // namespace ile::cli
