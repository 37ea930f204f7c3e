#include "ile/experiment/spec.h"
#include "ile/experiment/spec_keys.h"

#include "ile/data/utf8.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <algorithm>
#include <limits>
#include <set>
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
  else if constexpr (NamedValue<T>::named) return NamedValue<T>::name(value);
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
  if constexpr (NamedValue<T>::named) {
    named(NamedValue<T>::parse);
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

namespace {

// The value at "section.name" of a config, or null.
const nlohmann::json* at_path(const nlohmann::json& config, const std::string& path) {
  const std::size_t dot = path.find('.');
  const std::string section = path.substr(0, dot), name = path.substr(dot + 1);
  if (!config.is_object() || !config.contains(section) || !config[section].is_object() ||
      !config[section].contains(name))
    return nullptr;
  return &config[section][name];
}

// `key`'s value in a recorded config: at its path, else where an earlier ILE recorded it; null when absent.
const nlohmann::json* recorded(const nlohmann::json& config, const Key& key) {
  if (const nlohmann::json* value = at_path(config, key.path())) return value;
  return key.formerly ? at_path(config, key.formerly) : nullptr;
}

}  // namespace

void from_json(const nlohmann::json& json, ExperimentSpec& s) {
  if (!json.is_object()) throw SpecError("config", "is not an object of sections");
  for_each_key(s, [&json](const Key& key, auto& field) {
    if (const nlohmann::json* value = recorded(json, key)) read_value(*value, key.path(), field);
  });
}

namespace {

bool compared(Effect effect, Compared what) {
  switch (what) {
    case Compared::results: return effect == Effect::results || effect == Effect::seed;
    case Compared::beyond_seeds: return effect == Effect::results;
    case Compared::between_ranks: return effect != Effect::placement;
  }
  return true;
}

// Configs recorded before the typed ExperimentSpec held CLI11's text of a boolean, which read back as 0 or 1.
bool same_value(const nlohmann::json& a, const nlohmann::json& b) {
  if (a.is_number_integer() && b.is_boolean()) return a == (b.get<bool>() ? 1 : 0);
  if (a.is_boolean() && b.is_number_integer()) return b == (a.get<bool>() ? 1 : 0);
  return a == b;
}

}  // namespace

std::vector<std::string> config_differences(const nlohmann::json& stored, const nlohmann::json& given, Compared what) {
  std::vector<std::string> differences;
  const auto compare = [&differences](const std::string& path, const nlohmann::json* a, const nlohmann::json* b) {
    if (a == nullptr || b == nullptr || !same_value(*a, *b))
      differences.push_back(path + ": " + (a ? a->dump() : "absent") + " -> " + (b ? b->dump() : "absent"));
  };
  std::set<std::string> known;
  const ExperimentSpec defaults;
  for_each_key(defaults, [&](const Key& key, const auto&) {
    known.insert(key.path());
    if (key.formerly) known.insert(key.formerly);
    if (!compared(key.effect, what)) return;
    const nlohmann::json absent = key.absent_means ? nlohmann::json::parse(key.absent_means) : nlohmann::json();
    const nlohmann::json* a = recorded(stored, key);
    const nlohmann::json* b = recorded(given, key);
    compare(key.path(), a ? a : key.absent_means ? &absent : nullptr, b ? b : key.absent_means ? &absent : nullptr);
  });
  // A key this ILE does not know (another version's) may change results: it counts.
  std::set<std::string> unknown;
  for (const nlohmann::json* side : {&stored, &given})
    if (side->is_object())
      for (const auto& [section, keys] : side->items())
        if (keys.is_object())
          for (const auto& [name, value] : keys.items())
            if (!known.count(section + "." + name)) unknown.insert(section + "." + name);
  for (const std::string& path : unknown) compare(path, at_path(stored, path), at_path(given, path));
  return differences;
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
  for_each_key(s, [&s, last](const Key& key, const auto& field) {
    if constexpr (std::is_same_v<std::decay_t<decltype(field)>, std::uint64_t>) {
      if (key.effect == Effect::seed && static_cast<double>(field) + static_cast<double>(last) > kMaxSeed)
        throw SpecError("seeds", std::to_string(s.seeds) + " runs would move " + key.path() + " " +
                                     std::to_string(field) + " beyond " +
                                     std::to_string(static_cast<std::uint64_t>(kMaxSeed)) +
                                     ", the largest seed: lower " + key.path() + " or --seeds");
    }
  });
}

std::string seed_summary(const ExperimentSpec& s) {
  std::string summary;
  for_each_key(s, [&summary](const Key& key, const auto& field) {
    if constexpr (std::is_same_v<std::decay_t<decltype(field)>, std::uint64_t>)
      if (key.effect == Effect::seed)
        summary += (summary.empty() ? "" : ", ") + key.path() + " " + std::to_string(field);
  });
  return summary;
}

std::string seed_key_names() {
  std::vector<std::string> names;
  const ExperimentSpec defaults;
  for_each_key(defaults, [&names](const Key& key, const auto&) {
    if (key.effect == Effect::seed) names.push_back(key.path());
  });
  std::string text;
  for (std::size_t i = 0; i < names.size(); ++i)
    text += (i == 0 ? "" : i + 1 == names.size() ? " and " : ", ") + names[i];
  return text;
}

namespace {

// A key's default as the table shows it: `text`, a number, or — for an empty text.
std::string shown_default(const nlohmann::json& value) {
  if (value.is_string()) return value.get<std::string>().empty() ? "—" : "`" + value.get<std::string>() + "`";
  if (value.is_array()) {
    std::string runs;
    for (const nlohmann::json& run : value) runs += (runs.empty() ? "" : ",") + run.dump();
    return runs;
  }
  return value.dump();
}

// What a key accepts beyond its type: its choices or its range.
template <typename T>
std::string accepted(const Key& key) {
  if (key.accepts) return key.accepts;
  std::vector<std::string> choices = key.choices;
  if constexpr (NamedValue<T>::named) choices = NamedValue<T>::choices();
  if (!choices.empty()) {
    std::string text;
    for (const std::string& choice : choices) text += (text.empty() ? "" : ", ") + ("`" + choice + "`");
    return text;
  }
  if constexpr (std::is_same_v<T, bool>) {
    return "true, false";
  } else if constexpr (std::is_arithmetic_v<T> || std::is_same_v<T, std::vector<int>>) {
    const bool bounded = std::isfinite(key.bounds.low) || std::isfinite(key.bounds.high);
    return bounded ? key.bounds.text() : "any number";
  }
  return std::is_same_v<T, std::filesystem::path> ? "a path" : "text";
}

const char* effect_name(Effect effect) {
  switch (effect) {
    case Effect::results: return "results";
    case Effect::seed: return "results (a seed)";
    case Effect::protocol: return "how ranks share work";
    case Effect::placement: return "nothing computed";
  }
  return "";
}

// A help text inside a table cell: a literal | would end the cell.
std::string cell(std::string text) {
  for (std::size_t at = text.find('|'); at != std::string::npos; at = text.find('|', at + 2))
    text.replace(at, 1, "\\|");
  return text;
}

}  // namespace

std::string key_table_markdown() {
  const ExperimentSpec defaults;
  nlohmann::json values;
  to_json(values, defaults);
  std::string table = "| key | default | accepts | changes | meaning |\n|---|---|---|---|---|\n";
  for_each_key(defaults, [&](const Key& key, const auto& field) {
    using T = std::decay_t<decltype(field)>;
    table += "| `" + key.path() + "` | " + shown_default(values[key.section][key.name]) + " | " + accepted<T>(key) +
             " | " + effect_name(key.effect) + " | " + cell(key.help) + " |\n";
  });
  return table;
}

std::vector<ExperimentSpec> repetitions(const ExperimentSpec& s) {
  validate(s);
  std::vector<ExperimentSpec> runs;
  for (const int data_run : s.data.runs)
    for (std::size_t i = 0; i < s.seeds; ++i) {
      ExperimentSpec& one = runs.emplace_back(s);
      one.data.runs = {data_run};
      for_each_key(one, [i](const Key& key, auto& field) {
        if constexpr (std::is_same_v<std::decay_t<decltype(field)>, std::uint64_t>)
          if (key.effect == Effect::seed) field += i;
      });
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
