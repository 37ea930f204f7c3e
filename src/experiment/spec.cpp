#include "ile/experiment/spec.h"

#include "ile/data/utf8.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <limits>
#include <type_traits>
#include <utility>

namespace ile::experiment {

SpecError::SpecError(std::string key, const std::string& reason)
    : std::invalid_argument(key + ": " + reason), key_(std::move(key)), reason_(reason) {}

namespace {

std::string mode_name(DistSpec::Mode mode) { return mode == DistSpec::Mode::jobs ? "jobs" : "data"; }

// Every key of the spec: visit(section, key, field) for each, with Spec an ExperimentSpec or a const one. The
// one list that to_json, from_json and validate share.
template <typename Spec, typename Visit>
void for_each_key(Spec& s, Visit&& visit) {
  auto& d = s.data;
  visit("data", "source", d.source);
  visit("data", "manifest", d.manifest);
  visit("data", "root", d.core50.root);
  visit("data", "filelists", d.core50.filelists);
  visit("data", "scenario", d.core50.scenario);
  visit("data", "run", d.runs);
  visit("data", "label_level", d.core50.label_level);
  visit("data", "allow_missing", d.core50.allow_missing);
  visit("data", "class_names", d.core50.class_names);
  visit("data", "pack", d.pack);
  visit("data", "test_subsample", d.test_subsample);
  visit("data", "full_test_at_end", d.full_test_at_end);
  visit("data", "dir", d.fashion.dir);
  visit("data", "classes_per_batch", d.fashion.classes_per_batch);
  visit("data", "train_per_class", d.fashion.train_per_class);
  visit("data", "test_per_class", d.fashion.test_per_class);
  visit("data", "seed", d.fashion.seed);
  visit("descriptor", "kind", s.descriptor.kind);
  visit("descriptor", "size", s.descriptor.size);
  visit("descriptor", "vocabulary", s.descriptor.vocabulary);
  auto& e = s.descriptor.encoder;
  visit("encoder", "weights", e.weights);
  visit("encoder", "input_size", e.input_size);
  visit("encoder", "normalize", e.normalize);
  visit("encoder", "gap512", e.gap512);
  visit("encoder", "channels_last", e.channels_last);
  visit("encoder", "optimize_inference", e.optimize_inference);
  visit("encoder", "batch_size", e.batch_size);
  visit("learner", "variant", s.variant);
  auto& f = s.train.finetune;
  visit("train", "head_epochs", f.head_epochs);
  visit("train", "head_lr", f.head_lr);
  visit("train", "all_epochs", f.all_epochs);
  visit("train", "all_lr", f.all_lr);
  visit("train", "offline_epochs", s.train.offline_epochs);
  visit("train", "offline_lr", s.train.offline_lr);
  visit("train", "batch_size", f.batch_size);
  visit("train", "momentum", f.momentum);
  visit("train", "weight_decay", f.weight_decay);
  visit("train", "seed", f.seed);
  visit("train", "augment", f.augment);
  visit("memory", "cap", s.memory.cap);
  visit("memory", "policy", s.memory.policy);
  visit("memory", "metric", s.memory.metric);
  visit("memory", "k", s.memory.k);
  visit("memory", "n_updates", s.memory.n_updates);
  visit("memory", "unknown_distance", s.memory.unknown_distance);
  visit("run", "seed", s.seed);
  visit("run", "threads", s.threads);
  visit("checkpoint", "every", s.checkpoint_every);
  visit("checkpoint", "keep", s.checkpoint_keep);
  visit("output", "dir", s.output_dir);
  auto& w = s.dist.world;
  visit("dist", "world_size", w.world_size);
  visit("dist", "rank", w.rank);
  visit("dist", "master_addr", w.master_addr);
  visit("dist", "master_port", w.master_port);
  visit("dist", "timeout", w.timeout_seconds);
  visit("dist", "sync_batchnorm", w.sync_batchnorm);
  visit("dist", "mode", s.dist.mode);
}

DistSpec::Mode parse_mode(const std::string& name) {
  if (name == "data" || name == "0") return DistSpec::Mode::data;
  if (name == "jobs" || name == "1") return DistSpec::Mode::jobs;
  throw std::invalid_argument("'" + name + "' is not data or jobs");
}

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
  for_each_key(s, [&json](const char* section, const char* key, const auto& field) {
    json[section][key] = written(field);
  });
}

void from_json(const nlohmann::json& json, ExperimentSpec& s) {
  if (!json.is_object()) throw SpecError("config", "is not an object of sections");
  for_each_key(s, [&json](const char* section, const char* key, auto& field) {
    if (json.contains(section) && json[section].is_object() && json[section].contains(key))
      read_value(json[section][key], std::string(section) + "." + key, field);
  });
}

void validate(const ExperimentSpec& s) {
  for_each_key(s, [](const char* section, const char* key, const auto& field) {
    using T = std::decay_t<decltype(field)>;
    if constexpr (std::is_same_v<T, std::string> || std::is_same_v<T, std::filesystem::path>) {
      if (!data::is_valid_utf8(written(field).template get<std::string>()))
        throw SpecError(std::string(section) + "." + key,
                        "is not valid UTF-8: results.json and checkpoints record it as text");
    }
  });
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
