#include "ile/experiment/spec.h"
#include "ile/experiment/spec_keys.h"

#include "ile/data/utf8.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <algorithm>
#include <limits>
#include <type_traits>
#include <utility>

namespace ile::experiment {

SpecError::SpecError(std::string key, const std::string& reason)
    : std::invalid_argument(key + ": " + reason), key_(std::move(key)), reason_(reason) {}

std::vector<int> parse_data_runs(const std::string& text) {
  const auto number = [&text](const std::string& part) {
    std::size_t used = 0;
    long value = -1;
    try {
      value = std::stol(part, &used);
    } catch (const std::exception&) {
    }
    if (part.empty() || used != part.size() || value < 0 || value > kMaxDataRun || part[0] == '+' || part[0] == '-')
      throw std::invalid_argument("'" + text + "' is not a run, a range A-B or a comma-separated list of them");
    return static_cast<int>(value);
  };
  std::vector<int> runs;
  std::size_t begin = 0;
  while (begin <= text.size()) {
    const std::size_t comma = std::min(text.find(',', begin), text.size());
    const std::string part = text.substr(begin, comma - begin);
    const std::size_t dash = part.find('-', 1);
    const int first = number(part.substr(0, dash));
    const int last = dash == std::string::npos ? first : number(part.substr(dash + 1));
    if (last < first) throw std::invalid_argument("'" + part + "': a range runs upwards, as in 0-9");
    for (int run = first; run <= last; ++run) {
      if (std::find(runs.begin(), runs.end(), run) != runs.end())
        throw std::invalid_argument("'" + text + "' gives run " + std::to_string(run) + " twice");
      runs.push_back(run);
    }
    begin = comma + 1;
  }
  return runs;
}

std::string mode_name(DistSpec::Mode mode) { return mode == DistSpec::Mode::jobs ? "jobs" : "data"; }

DistSpec::Mode parse_mode(const std::string& name) {
  if (name == "data" || name == "0") return DistSpec::Mode::data;
  if (name == "jobs" || name == "1") return DistSpec::Mode::jobs;
  throw std::invalid_argument("'" + name + "' is not data or jobs");
}

std::string core50_scenario_problem(const std::string& scenario) {
  try {
    data::core50_scenario(scenario);
    return {};
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
}

namespace {

// A value as results.json records it: names for the named values, text for paths, one number for one data run.
template <typename T>
nlohmann::json written(const T& value) {
  if constexpr (std::is_same_v<T, std::filesystem::path>) return value.string();
  else if constexpr (std::is_same_v<T, Variant>) return value.name();
  else if constexpr (std::is_same_v<T, memory::Policy>) return memory::policy_name(value);
  else if constexpr (std::is_same_v<T, memory::Metric>) return memory::metric_name(value);
  else if constexpr (std::is_same_v<T, DistSpec::Mode>) return mode_name(value);
  else if constexpr (std::is_same_v<T, std::vector<int>>) return value.size() == 1 ? nlohmann::json(value.front()) : nlohmann::json(value);
  else return value;
}

// `value` of key `name` into `field`, refusing a value of another type or outside T's range.
template <typename T>
void read_value(const nlohmann::json& value, const std::string& name, T& field) {
  const auto named = [&](auto parse) {
    // an enum's index is what configs before the typed spec recorded for dist.mode
    const std::string text = value.is_number_integer() ? value.dump() : value.is_string() ? value.get<std::string>() : "";
    if (text.empty()) throw SpecError(name, value.dump() + " is not a name");
    try {
      field = parse(text);
    } catch (const std::invalid_argument& e) {
      throw SpecError(name, e.what());
    }
  };
  if constexpr (std::is_same_v<T, Variant>) {
    named(Variant::parse);
  } else if constexpr (std::is_same_v<T, memory::Policy>) {
    named(memory::parse_policy);
  } else if constexpr (std::is_same_v<T, memory::Metric>) {
    named(memory::parse_metric);
  } else if constexpr (std::is_same_v<T, DistSpec::Mode>) {
    named(parse_mode);
  } else if constexpr (std::is_same_v<T, std::vector<int>>) {
    const nlohmann::json list = value.is_array() ? value : nlohmann::json::array({value});
    if (list.empty()) throw SpecError(name, "is an empty list");
    field.clear();
    for (const nlohmann::json& element : list) read_value(element, name, field.emplace_back());
  } else if constexpr (std::is_same_v<T, bool>) {
    // 0 and 1: what configs recorded before the typed spec hold (CLI11's text of a boolean)
    if (value.is_number_integer() && (value == 0 || value == 1)) {
      field = value == 1;
      return;
    }
    if (!value.is_boolean()) throw SpecError(name, value.dump() + " is not true or false");
    field = value.get<bool>();
  } else if constexpr (std::is_arithmetic_v<T>) {
    if (!value.is_number()) throw SpecError(name, value.dump() + " is not a number");
    const double number = value.get<double>();
    if (std::is_integral_v<T> && (!value.is_number_integer() && number != std::floor(number)))
      throw SpecError(name, value.dump() + " is not a whole number");
    if (!(number >= static_cast<double>(std::numeric_limits<T>::lowest()) &&
          number <= static_cast<double>(std::numeric_limits<T>::max())))
      throw SpecError(name, value.dump() + " is out of range");
    field = value.is_number_unsigned()  ? static_cast<T>(value.get<std::uint64_t>())
            : value.is_number_integer() ? static_cast<T>(value.get<std::int64_t>())
                                        : static_cast<T>(number);
  } else {
    if (!value.is_string()) throw SpecError(name, value.dump() + " is not text");
    field = T(value.get<std::string>());
  }
}

}  // namespace

void to_json(nlohmann::json& json, const ExperimentSpec& s) {
  json = nlohmann::json::object();
  for_each_key(s, [&json](const Key& key, const auto& field) { json[key.section][key.name] = written(field); });
}

void from_json(const nlohmann::json& json, ExperimentSpec& s) {
  if (!json.is_object()) throw SpecError("config", "is not an object of sections");
  for_each_key(s, [&json](const Key& key, auto& field) {
    if (json.contains(key.section) && json[key.section].is_object() && json[key.section].contains(key.name))
      read_value(json[key.section][key.name], key.path(), field);
  });
}

void validate(const ExperimentSpec& s) {
  for_each_key(s, [](const Key& key, const auto& field) {
    using T = std::decay_t<decltype(field)>;
    const auto refuse = [&key](const std::string& reason) { throw SpecError(key.path(), reason); };
    const auto check_number = [&](double value) {
      if (!key.bounds.contains(value)) refuse("must be in " + key.bounds.text() + ", not " + Bounds::number(value));
    };
    if constexpr (std::is_same_v<T, std::string> || std::is_same_v<T, std::filesystem::path>) {
      const std::string text = written(field).template get<std::string>();
      if (!data::is_valid_utf8(text)) refuse("is not valid UTF-8: results.json and checkpoints record it as text");
      if (!key.choices.empty() && std::find(key.choices.begin(), key.choices.end(), text) == key.choices.end()) {
        std::string names;
        for (const std::string& choice : key.choices) names += (names.empty() ? "" : ", ") + choice;
        refuse("'" + text + "' is not one of " + names);
      }
      if (key.check)
        if (const std::string problem = key.check(text); !problem.empty()) refuse(problem);
    } else if constexpr (std::is_same_v<T, std::vector<int>>) {
      if (field.empty()) refuse("gives no run");
      for (std::size_t i = 0; i < field.size(); ++i) {
        check_number(field[i]);
        if (std::find(field.begin(), field.begin() + i, field[i]) != field.begin() + i)
          refuse("gives run " + std::to_string(field[i]) + " twice");
      }
    } else if constexpr (std::is_arithmetic_v<T> && !std::is_same_v<T, bool>) {
      check_number(static_cast<double>(field));
    }
  });
  if (!(s.seeds >= 1 && s.seeds <= kMaxRepetitions))
    throw SpecError("seeds", "must be in [1, " + std::to_string(static_cast<int>(kMaxRepetitions)) + "], not " +
                                 std::to_string(s.seeds));
  if (s.data.runs.size() > 1 && s.data.source != "core50")
    throw SpecError("data.run", "several runs are CORe50's, and data.source is " + s.data.source);
  const std::size_t last = s.seeds - 1;
  for (const auto& [key, seed] : {std::pair<const char*, std::uint64_t>{"run.seed", s.seed},
                                  {"train.seed", s.train.finetune.seed},
                                  {"data.seed", s.data.fashion.seed}})
    if (static_cast<double>(seed) + static_cast<double>(last) > kMaxSeed)
      throw SpecError("seeds", std::to_string(s.seeds) + " runs would move " + key + " " + std::to_string(seed) +
                                   " beyond " + std::to_string(static_cast<std::uint64_t>(kMaxSeed)) +
                                   ", the largest seed: lower " + key + " or --seeds");
}

std::vector<ExperimentSpec> repetitions(const ExperimentSpec& s) {
  validate(s);
  std::vector<ExperimentSpec> runs;
  for (const int data_run : s.data.runs)
    for (std::size_t i = 0; i < s.seeds; ++i) {
      ExperimentSpec& one = runs.emplace_back(s);
      one.data.runs = {data_run};
      one.seed += i;
      one.train.finetune.seed += i;
      one.data.fashion.seed += i;
    }
  return runs;
}

std::string repetition_name(const ExperimentSpec& s, const ExperimentSpec& one) {
  std::string name;
  if (s.data.runs.size() > 1) name = "run " + std::to_string(one.data.runs.front());
  if (s.seeds > 1) name += (name.empty() ? "seed " : " seed ") + std::to_string(one.seed);
  return name;
}

std::filesystem::path repetition_folder(const std::filesystem::path& dir, const ExperimentSpec& s,
                                        const ExperimentSpec& one) {
  std::filesystem::path folder = dir;
  if (s.data.runs.size() > 1) folder /= "run-" + std::to_string(one.data.runs.front());
  if (s.seeds > 1) folder /= "seed-" + std::to_string(one.seed);
  return folder;
}

}  // namespace ile::experiment
