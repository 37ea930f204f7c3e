#include "options.h"

#include "ile/experiment/spec_keys.h"

#include <spdlog/spdlog.h>
#include <toml++/toml.h>

#include <cmath>
#include <cstdio>
#include <iomanip>
#include <limits>
#include <map>
#include <sstream>

namespace ile::cli {

CLI::Option* add_threads_option(CLI::App& command, int& threads, const std::string& name) {
  const CLI::Validator counts = count_within(0, runtime::kMostThreads);
  return command
      .add_option(name, threads, experiment::kThreadsHelp)
      ->capture_default_str()
      ->transform(CLI::Validator(
          [counts](std::string& value) {
            if (value != "auto") return counts(value);
            value = std::to_string(runtime::kAutoThreads);
            return std::string();
          },
          "auto or 0.." + std::to_string(runtime::kMostThreads)));
}

CLI::Option* add_inference_threads_option(CLI::App& command, int& threads) {
  threads = runtime::kAutoThreads;
  return add_threads_option(command, threads)
      ->description(std::string(runtime::kThreadsHelp) +
                    "; auto by default here: results differ from a fixed count's only in the last bits")
      ->default_str("auto");
}

namespace {

// The current path of a key that configs of an earlier ILE wrote as `path`, or "".
std::string renamed_key(const std::string& path) {
  std::string renamed;
  const experiment::ExperimentSpec defaults;
  experiment::for_each_key(defaults, [&](const experiment::Key& key, const auto&) {
    if (key.formerly != nullptr && path == key.formerly) renamed = key.path();
  });
  return renamed;
}

std::string where(const std::string& file, const toml::source_region& source) {
  return file + ":" + std::to_string(source.begin.line) + ":" + std::to_string(source.begin.column);
}

// A TOML value as the text CLI11 parses into the option (floats round-trip exactly; nan and inf stay words,
// which the options' finite checks refuse).
std::string option_text(const toml::node& value, const std::string& file, const std::string& key) {
  if (const auto* text = value.as_string()) return text->get();
  if (const auto* flag = value.as_boolean()) return flag->get() ? "true" : "false";
  if (const auto* integer = value.as_integer()) return std::to_string(integer->get());
  if (const auto* real = value.as_floating_point()) {
    std::ostringstream out;
    out << std::setprecision(17) << real->get();
    return out.str();
  }
  throw CLI::ConfigError(where(file, value.source()) + ": " + key + " takes a string, number or boolean");
}

// A value of the TOML type the key takes: a number for a numeric key (not the string "3"), true or false for a
// flag, and an array only for a key of several values. CLI11 would otherwise read all of them from their text.
void require_toml_type(const toml::node& value, const CLI::Option& option, const std::string& at) {
  if (value.is_array()) {
    if (option.get_items_expected_max() <= 1)
      throw CLI::ConfigError(at + " takes one value, not an array" +
                             (option.get_type_name().find("RUNS") != std::string::npos ? std::string(" (write data.run = \"0,3,5-7\")")
                                                                            : ""));
    for (const toml::node& element : *value.as_array()) require_toml_type(element, option, at);
    return;
  }
  // CLI11 names the type first, then its validators: "INT:[1, 1000000]".
  const std::string type = option.get_type_name();
  const bool real = type.rfind("FLOAT", 0) == 0;
  const bool numeric = real || type.rfind("INT", 0) == 0 || type.rfind("UINT", 0) == 0;
  // A word a numeric key also takes ("auto" threads) is left to the key's own check.
  const auto is_number_text = [](const std::string& text) {
    char* end = nullptr;
    std::strtod(text.c_str(), &end);
    return !text.empty() && end == text.c_str() + text.size();
  };
  if (numeric && value.is_string() && is_number_text(value.as_string()->get()))
    throw CLI::ConfigError(at + " takes a number, not the string \"" + value.as_string()->get() + "\" (drop the quotes)");
  if (numeric && !value.is_string() && !(value.is_integer() || (real && value.is_floating_point())))
    throw CLI::ConfigError(at + " takes " + (real ? "a number" : "a whole number") + ", not " + option_text(value, "", ""));
  if (type.rfind("BOOLEAN", 0) == 0 && !value.is_boolean())
    throw CLI::ConfigError(at + " takes true or false");
}

}  // namespace

std::vector<CLI::ConfigItem> SectionedConfig::from_config(std::istream& input) const {
  // The keys belong to the innermost subcommand given ("bench core50" as well as "run").
  std::vector<std::string> parents;
  const CLI::App* command = &root_;
  while (!command->get_subcommands().empty()) {
    command = command->get_subcommands().front();
    parents.push_back(command->get_name());
  }
  if (parents.empty()) throw CLI::ConfigError("--config needs a subcommand that takes it, e.g. `ile run --config F`");
  std::string command_name = parents.front();
  for (std::size_t i = 1; i < parents.size(); ++i) command_name += " " + parents[i];
  const std::string file = root_.get_option("--config")->as<std::string>();
  const std::string text{std::istreambuf_iterator<char>(input), std::istreambuf_iterator<char>()};
  toml::table table;
  try {
    table = toml::parse(text, file);  // a UTF-8 BOM is skipped; duplicate keys and tables are errors
  } catch (const toml::parse_error& error) {
    throw CLI::ConfigError(where(file, error.source()) + ": " + std::string(error.description()));
  }
  // toml++ 3.3 takes some non-ASCII characters outside strings for white space (marzer/tomlplusplus#295), so
  // such a file parses to nothing: a file with content but no keys is refused rather than run on defaults.
  if (table.empty()) {
    std::istringstream lines(text.rfind("\xEF\xBB\xBF", 0) == 0 ? text.substr(3) : text);
    std::string line;
    for (std::size_t number = 1; std::getline(lines, line); ++number) {
      const std::size_t first = line.find_first_not_of(" \t\r");
      if (first != std::string::npos && line[first] != '#')
        throw CLI::ConfigError(file + ":" + std::to_string(number) + ": not a TOML [section] or key = value line");
    }
  }
  std::vector<CLI::ConfigItem> flat;
  for (const auto& [section, keys] : table) {
    const toml::table* entries = keys.as_table();
    if (entries == nullptr)
      throw CLI::ConfigError(where(file, keys.source()) + ": " + std::string(section.str()) +
                             " must be a [section] of keys, e.g. [memory] cap = 20");
    for (const auto& [key, value] : *entries) {
      CLI::ConfigItem item;
      item.name = std::string(section.str()) + "." + std::string(key.str());
      item.parents = parents;
      if (value.is_table()) throw CLI::ConfigError(where(file, value.source()) + ": " + item.name + " is a table");
      const CLI::Option* option = command->get_option_no_throw("--" + item.name);
      if (option == nullptr) {
        const std::string renamed = renamed_key(item.name);
        if (!renamed.empty())
          throw CLI::ConfigError(where(file, value.source()) + ": " + item.name + " is now " + renamed +
                                 " (the same setting under its new name)");
        throw CLI::ConfigError(where(file, value.source()) + ": unknown key " + item.name + " for `ile " +
                               command_name + "` (`ile " + command_name + " --help` lists the keys)");
      }
      require_toml_type(value, *option, where(file, value.source()) + ": " + item.name);
      if (const toml::array* values = value.as_array()) {
        for (const toml::node& element : *values) item.inputs.push_back(option_text(element, file, item.name));
      } else {
        item.inputs = {option_text(value, file, item.name)};
      }
      flat.push_back(std::move(item));
    }
  }
  return flat;
}

void add_config_option(CLI::App& root) {
  root.set_config("--config", "", "run, ablate, forgetting: TOML file whose [section] keys set --section.key");
  root.config_formatter(std::make_shared<SectionedConfig>(root));
  root.allow_config_extras(CLI::config_extras_mode::error);
}

CLI::Validator bounded(double low, double high, bool open_low, bool open_high, bool whole) {
  const std::string range = experiment::Bounds{low, high, open_low, open_high}.text();
  return CLI::Validator(
      [=](const std::string& text) -> std::string {
        char* end = nullptr;
        const double value = std::strtod(text.c_str(), &end);
        if (text.empty() || end != text.c_str() + text.size()) return "'" + text + "' is not a number";
        if (!std::isfinite(value)) return "must be finite, not " + text;
        if (whole && value != std::floor(value)) return "must be a whole number, not " + text;
        if (value < low || value > high || (open_low && value == low) || (open_high && value == high))
          return "must be in " + range + ", not " + text;
        return {};
      },
      (whole ? "INT in " : "NUMBER in ") + range);
}

CLI::Validator within(double low, double high, const std::string& open_ends) {
  return bounded(low, high, open_ends.find('(') != std::string::npos, open_ends.find(')') != std::string::npos,
                 false);
}

CLI::Validator count_within(double low, double high) { return bounded(low, high, false, false, true); }

CLI::Option* add_force_flag(CLI::App& command, bool& force) {
  return command.add_flag("--force", force,
                          "write --out even where it is not what this command writes: a foreign file is replaced, a "
                          "folder's contents that ile did not write are kept in <out>.old.<process id>; without it "
                          "such a target is refused");
}

}  // namespace ile::cli
