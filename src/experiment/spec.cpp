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

// The text-valued keys, for the UTF-8 rule.
std::vector<std::pair<const char*, std::string>> texts(const ExperimentSpec& s) {
  return {{"data.source", s.data.source},
          {"data.manifest", s.data.manifest.string()},
          {"data.root", s.data.core50.root.string()},
          {"data.filelists", s.data.core50.filelists.string()},
          {"data.scenario", s.data.core50.scenario},
          {"data.label_level", s.data.core50.label_level},
          {"data.class_names", s.data.core50.class_names.string()},
          {"data.pack", s.data.pack.string()},
          {"data.dir", s.data.fashion.dir.string()},
          {"descriptor.kind", s.descriptor.kind},
          {"descriptor.vocabulary", s.descriptor.vocabulary.string()},
          {"encoder.weights", s.descriptor.encoder.weights.string()},
          {"output.dir", s.output_dir.string()},
          {"dist.master_addr", s.dist.world.master_addr}};
}

// config[section][key] into `field` when present, refusing a value of another type or outside T's range.
template <typename T>
void read(const nlohmann::json& config, const char* section, const char* key, T& field) {
  if (!config.contains(section) || !config[section].is_object() || !config[section].contains(key)) return;
  const nlohmann::json& value = config[section][key];
  const std::string name = std::string(section) + "." + key;
  if constexpr (std::is_same_v<T, bool>) {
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

// A name-valued key: `parse` throws std::invalid_argument listing the valid names.
template <typename T, typename Parse>
void read_name(const nlohmann::json& config, const char* section, const char* key, T& field, Parse parse) {
  std::string name;
  if (!config.contains(section) || !config[section].is_object() || !config[section].contains(key)) return;
  if (const nlohmann::json& value = config[section][key]; value.is_number_integer())
    name = value.dump();  // an enum's index, as configs before the typed spec recorded dist.mode
  else
    read(config, section, key, name);
  try {
    field = parse(name);
  } catch (const std::invalid_argument& e) {
    throw SpecError(std::string(section) + "." + key, e.what());
  }
}

}  // namespace

void to_json(nlohmann::json& json, const ExperimentSpec& s) {
  const DataSpec& d = s.data;
  const descriptors::EncoderConfig& e = s.descriptor.encoder;
  const train::FinetuneConfig& f = s.train.finetune;
  json = {
      {"data",
       {{"source", d.source},
        {"manifest", d.manifest.string()},
        {"root", d.core50.root.string()},
        {"filelists", d.core50.filelists.string()},
        {"scenario", d.core50.scenario},
        {"run", d.runs.size() == 1 ? nlohmann::json(d.runs.front()) : nlohmann::json(d.runs)},
        {"label_level", d.core50.label_level},
        {"allow_missing", d.core50.allow_missing},
        {"class_names", d.core50.class_names.string()},
        {"pack", d.pack.string()},
        {"test_subsample", d.test_subsample},
        {"full_test_at_end", d.full_test_at_end},
        {"dir", d.fashion.dir.string()},
        {"classes_per_batch", d.fashion.classes_per_batch},
        {"train_per_class", d.fashion.train_per_class},
        {"test_per_class", d.fashion.test_per_class},
        {"seed", d.fashion.seed}}},
      {"descriptor",
       {{"kind", s.descriptor.kind}, {"size", s.descriptor.size}, {"vocabulary", s.descriptor.vocabulary.string()}}},
      {"encoder",
       {{"weights", e.weights.string()},
        {"input_size", e.input_size},
        {"normalize", e.normalize},
        {"gap512", e.gap512},
        {"channels_last", e.channels_last},
        {"optimize_inference", e.optimize_inference},
        {"batch_size", e.batch_size}}},
      {"learner", {{"variant", s.variant.name()}}},
      {"train",
       {{"head_epochs", f.head_epochs},
        {"head_lr", f.head_lr},
        {"all_epochs", f.all_epochs},
        {"all_lr", f.all_lr},
        {"offline_epochs", s.train.offline_epochs},
        {"offline_lr", s.train.offline_lr},
        {"batch_size", f.batch_size},
        {"momentum", f.momentum},
        {"weight_decay", f.weight_decay},
        {"seed", f.seed},
        {"augment", f.augment}}},
      {"memory",
       {{"cap", s.memory.cap},
        {"policy", memory::policy_name(s.memory.policy)},
        {"metric", memory::metric_name(s.memory.metric)},
        {"k", s.memory.k},
        {"n_updates", s.memory.n_updates},
        {"unknown_distance", s.memory.unknown_distance}}},
      {"run", {{"seed", s.seed}, {"threads", s.threads}}},
      {"checkpoint", {{"every", s.checkpoint_every}, {"keep", s.checkpoint_keep}}},
      {"output", {{"dir", s.output_dir.string()}}},
      {"dist",
       {{"world_size", s.dist.world.world_size},
        {"rank", s.dist.world.rank},
        {"master_addr", s.dist.world.master_addr},
        {"master_port", s.dist.world.master_port},
        {"timeout", s.dist.world.timeout_seconds},
        {"sync_batchnorm", s.dist.world.sync_batchnorm},
        {"mode", mode_name(s.dist.mode)}}},
  };
}

void from_json(const nlohmann::json& json, ExperimentSpec& s) {
  if (!json.is_object()) throw SpecError("config", "is not an object of sections");
  DataSpec& d = s.data;
  read(json, "data", "source", d.source);
  read(json, "data", "manifest", d.manifest);
  read(json, "data", "root", d.core50.root);
  read(json, "data", "filelists", d.core50.filelists);
  read(json, "data", "scenario", d.core50.scenario);
  if (json.contains("data") && json["data"].is_object() && json["data"].contains("run")) {
    const nlohmann::json& runs = json["data"]["run"];
    const nlohmann::json list = runs.is_array() ? runs : nlohmann::json::array({runs});
    d.runs.clear();
    for (const nlohmann::json& run : list) {
      int value = 0;
      read(nlohmann::json{{"data", {{"run", run}}}}, "data", "run", value);
      d.runs.push_back(value);
    }
    if (d.runs.empty()) throw SpecError("data.run", "is an empty list");
    d.core50.run = d.runs.front();
  }
  read(json, "data", "label_level", d.core50.label_level);
  read(json, "data", "allow_missing", d.core50.allow_missing);
  read(json, "data", "class_names", d.core50.class_names);
  read(json, "data", "pack", d.pack);
  read(json, "data", "test_subsample", d.test_subsample);
  read(json, "data", "full_test_at_end", d.full_test_at_end);
  read(json, "data", "dir", d.fashion.dir);
  read(json, "data", "classes_per_batch", d.fashion.classes_per_batch);
  read(json, "data", "train_per_class", d.fashion.train_per_class);
  read(json, "data", "test_per_class", d.fashion.test_per_class);
  read(json, "data", "seed", d.fashion.seed);
  read(json, "descriptor", "kind", s.descriptor.kind);
  read(json, "descriptor", "size", s.descriptor.size);
  read(json, "descriptor", "vocabulary", s.descriptor.vocabulary);
  descriptors::EncoderConfig& e = s.descriptor.encoder;
  read(json, "encoder", "weights", e.weights);
  read(json, "encoder", "input_size", e.input_size);
  read(json, "encoder", "normalize", e.normalize);
  read(json, "encoder", "gap512", e.gap512);
  read(json, "encoder", "channels_last", e.channels_last);
  read(json, "encoder", "optimize_inference", e.optimize_inference);
  read(json, "encoder", "batch_size", e.batch_size);
  read_name(json, "learner", "variant", s.variant, Variant::parse);
  train::FinetuneConfig& f = s.train.finetune;
  read(json, "train", "head_epochs", f.head_epochs);
  read(json, "train", "head_lr", f.head_lr);
  read(json, "train", "all_epochs", f.all_epochs);
  read(json, "train", "all_lr", f.all_lr);
  read(json, "train", "offline_epochs", s.train.offline_epochs);
  read(json, "train", "offline_lr", s.train.offline_lr);
  read(json, "train", "batch_size", f.batch_size);
  read(json, "train", "momentum", f.momentum);
  read(json, "train", "weight_decay", f.weight_decay);
  read(json, "train", "seed", f.seed);
  read(json, "train", "augment", f.augment);
  read(json, "memory", "cap", s.memory.cap);
  read_name(json, "memory", "policy", s.memory.policy, memory::parse_policy);
  read_name(json, "memory", "metric", s.memory.metric, memory::parse_metric);
  read(json, "memory", "k", s.memory.k);
  read(json, "memory", "n_updates", s.memory.n_updates);
  read(json, "memory", "unknown_distance", s.memory.unknown_distance);
  read(json, "run", "seed", s.seed);
  read(json, "run", "threads", s.threads);
  read(json, "checkpoint", "every", s.checkpoint_every);
  read(json, "checkpoint", "keep", s.checkpoint_keep);
  read(json, "output", "dir", s.output_dir);
  read(json, "dist", "world_size", s.dist.world.world_size);
  read(json, "dist", "rank", s.dist.world.rank);
  read(json, "dist", "master_addr", s.dist.world.master_addr);
  read(json, "dist", "master_port", s.dist.world.master_port);
  read(json, "dist", "timeout", s.dist.world.timeout_seconds);
  read(json, "dist", "sync_batchnorm", s.dist.world.sync_batchnorm);
  read_name(json, "dist", "mode", s.dist.mode, [](const std::string& name) {
    if (name == "data" || name == "0") return DistSpec::Mode::data;
    if (name == "jobs" || name == "1") return DistSpec::Mode::jobs;
    throw std::invalid_argument("'" + name + "' is not data or jobs");
  });
}

void validate(const ExperimentSpec& s) {
  for (const auto& [key, text] : texts(s))
    if (!data::is_valid_utf8(text)) throw SpecError(key, "is not valid UTF-8: results.json and checkpoints record it as text");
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
      one.data.core50.run = data_run;
      one.seed += i;
      one.train.finetune.seed += i;
      one.data.fashion.seed += i;
    }
  return runs;
}

std::string repetition_name(const ExperimentSpec& s, const ExperimentSpec& one) {
  std::string name;
  if (s.data.runs.size() > 1) name = "run " + std::to_string(one.data.core50.run);
  if (s.seeds > 1) name += (name.empty() ? "seed " : " seed ") + std::to_string(one.seed);
  return name;
}

std::filesystem::path repetition_folder(const std::filesystem::path& dir, const ExperimentSpec& s,
                                        const ExperimentSpec& one) {
  std::filesystem::path folder = dir;
  if (s.data.runs.size() > 1) folder /= "run-" + std::to_string(one.data.core50.run);
  if (s.seeds > 1) folder /= "seed-" + std::to_string(one.seed);
  return folder;
}

}  // namespace ile::experiment
