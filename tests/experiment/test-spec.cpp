#include "ile/dist/world.h"
#include "ile/experiment/pipeline.h"
#include "ile/experiment/spec.h"
#include "ile/experiment/spec_keys.h"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include <cmath>
#include <functional>
#include <type_traits>
#include <string>

namespace {

using ile::experiment::ExperimentSpec;
using ile::experiment::SpecError;
using ile::experiment::Variant;

// The key a SpecError names, or "" when `action` throws none.
std::string refused_key(const std::function<void()>& action, std::string* reason = nullptr) {
  try {
    action();
  } catch (const SpecError& e) {
    if (reason) *reason = e.reason();
    return e.key();
  }
  return "";
}

// `batches` batches of two labels with `per_label` 8x8 gray views each, labels 0, 1 in the first, 2, 3 next:
// a label's views are one random pattern, brightened by a step per view.
ile::data::Stream small_stream(int batches, int per_label) {
  ile::data::Stream stream;
  for (int b = 0; b < batches; ++b) {
    ile::data::Batch batch;
    for (int label = 2 * b; label < 2 * b + 2; ++label) {
      stream.label_names.push_back("label " + std::to_string(label));
      cv::Mat pattern(8, 8, CV_8UC1);
      cv::RNG rng(static_cast<std::uint64_t>(label) + 1);
      rng.fill(pattern, cv::RNG::UNIFORM, 0, 200);
      for (int i = 0; i < per_label; ++i) {
        ile::data::Sample sample;
        sample.image = pattern + cv::Scalar(3 * i);
        sample.label = label;
        batch.push_back(sample);
      }
    }
    stream.train_batches.push_back(batch);
  }
  stream.test = stream.train_batches.front();
  return stream;
}

TEST(ExperimentSpec, WritesEveryKeyWithItsRealType) {
  ExperimentSpec spec;
  spec.memory.unknown_distance = 0.25;
  const nlohmann::json json = spec;
  EXPECT_EQ(json["learner"]["variant"], "inc+d");
  EXPECT_EQ(json["memory"]["cap"], 20);
  EXPECT_EQ(json["memory"]["policy"], "closest");
  EXPECT_EQ(json["memory"]["metric"], "euclidean");
  EXPECT_TRUE(json["memory"]["unknown_distance"].is_number_float());
  EXPECT_EQ(json["memory"]["unknown_distance"], 0.25);
  EXPECT_TRUE(json["data"]["full_test_at_end"].is_boolean());  // CLI11's text would say 1
  EXPECT_TRUE(json["encoder"]["channels_last"].is_boolean());
  EXPECT_TRUE(json["train"]["head_lr"].is_number_float());
  EXPECT_TRUE(json["train"]["head_epochs"].is_number_integer());
  EXPECT_EQ(json["data"]["run"], 0);
  EXPECT_EQ(json["dist"]["mode"], "data");
  // A text that looks like a number stays text.
  spec.data.core50.class_names = "123";
  EXPECT_EQ(nlohmann::json(spec)["data"]["class_names"], "123");
  spec.data.runs = {0, 3, 5};
  EXPECT_EQ(nlohmann::json(spec)["data"]["run"], nlohmann::json::array({0, 3, 5}));
}

TEST(ExperimentSpec, ReadsBackWhatItWrote) {
  ExperimentSpec spec;
  spec.data.source = "core50";
  spec.data.runs = {2, 4};
  spec.descriptor.kind = "mobilenet_v2";
  spec.descriptor.encoder.channels_last = false;
  spec.variant = Variant::parse("inc+d+r");
  spec.train.finetune.all_lr = 3e-5;
  spec.memory.policy = ile::memory::Policy::combination;
  spec.memory.metric = ile::memory::Metric::cosine;
  spec.seed = 4294967295ULL;
  spec.dist.mode = ile::experiment::DistSpec::Mode::jobs;
  ExperimentSpec read;
  ile::experiment::from_json(nlohmann::json(spec), read);
  EXPECT_EQ(nlohmann::json(read), nlohmann::json(spec));
  EXPECT_EQ(read.variant.name(), "inc+d+r");
  EXPECT_EQ(read.data.runs, (std::vector<int>{2, 4}));
  EXPECT_EQ(read.seed, 4294967295ULL);
}

TEST(ExperimentSpec, ReadsTheConfigOfRunsBeforeTheTypedSpec) {
  // What results.json and checkpoints held when CLI11's text was recorded: booleans as 0/1, dist.mode's index.
  const nlohmann::json legacy = {{"data", {{"full_test_at_end", 0}, {"allow_missing", 1}}},
                                 {"encoder", {{"channels_last", 1}}},
                                 {"dist", {{"mode", 1}}},
                                 {"memory", {{"unknown_distance", 0}}}};
  ExperimentSpec spec;
  ile::experiment::from_json(legacy, spec);
  EXPECT_FALSE(spec.data.full_test_at_end);
  EXPECT_TRUE(spec.data.core50.allow_missing);
  EXPECT_TRUE(spec.descriptor.encoder.channels_last);
  EXPECT_EQ(spec.dist.mode, ile::experiment::DistSpec::Mode::jobs);
  EXPECT_EQ(spec.memory.unknown_distance, 0.0);
}

TEST(ExperimentSpec, ReadingRefusesAWrongValueNamingItsKey) {
  struct Case {
    const char* json;
    const char* key;
    const char* reason;
  };
  for (const Case& c : {Case{R"({"train": {"all_epochs": "many"}})", "train.all_epochs", "\"many\" is not a number"},
                        Case{R"({"train": {"all_epochs": 2.5}})", "train.all_epochs", "2.5 is not a whole number"},
                        Case{R"({"memory": {"cap": -5}})", "memory.cap", "-5 is out of range"},
                        Case{R"({"run": {"seed": 1e300}})", "run.seed", "1e+300 is out of range"},
                        Case{R"({"data": {"full_test_at_end": 2}})", "data.full_test_at_end", "2 is not true or false"},
                        Case{R"({"dist": {"mode": 2}})", "dist.mode", "'2' is not data or jobs"},
                        Case{R"({"learner": {"variant": "inc+x"}})", "learner.variant", "unknown variant 'inc+x'"},
                        Case{R"({"memory": {"policy": "newest"}})", "memory.policy", "newest"},
                        Case{R"({"data": {"run": []}})", "data.run", "is an empty list"},
                        Case{R"(5)", "config", "is not an object"}}) {
    ExperimentSpec spec;
    std::string reason;
    EXPECT_EQ(refused_key([&] { ile::experiment::from_json(nlohmann::json::parse(c.json), spec); }, &reason), c.key)
        << c.json;
    EXPECT_NE(reason.find(c.reason), std::string::npos) << c.json << ": " << reason;
  }
}

TEST(ExperimentSpec, ValidationNamesTheKeyThatBreaksARule) {
  ExperimentSpec spec;
  EXPECT_EQ(refused_key([&] { ile::experiment::validate(spec); }), "");
  ExperimentSpec text = spec;
  text.data.core50.class_names = "names\xff.txt";
  EXPECT_EQ(refused_key([&] { ile::experiment::validate(text); }), "data.class_names");
  ExperimentSpec runs = spec;
  runs.data.runs = {0, 1};
  EXPECT_EQ(refused_key([&] { ile::experiment::validate(runs); }), "data.run");
  runs.data.source = "core50";
  EXPECT_EQ(refused_key([&] { ile::experiment::validate(runs); }), "");
  ExperimentSpec seeds = spec;
  seeds.seeds = 2;
  seeds.train.finetune.seed = 4294967295ULL;
  std::string reason;
  EXPECT_EQ(refused_key([&] { ile::experiment::repetitions(seeds); }, &reason), "seeds");
  EXPECT_NE(reason.find("would move train.seed 4294967295 beyond 4294967295"), std::string::npos) << reason;
}

TEST(ExperimentSpec, ValidationAppliesEachKeysOwnRule) {
  const auto refused = [](const std::function<void(ExperimentSpec&)>& change, std::string* reason = nullptr) {
    ExperimentSpec spec;
    change(spec);
    return refused_key([&] { ile::experiment::validate(spec); }, reason);
  };
  std::string reason;
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.train.finetune.head_lr = 0; }, &reason), "train.head_lr");
  EXPECT_EQ(reason, "must be in (0, 1000], not 0");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.train.finetune.momentum = 1; }), "train.momentum");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.train.finetune.momentum = 0.99; }), "");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.memory.unknown_distance = std::nan(""); }), "memory.unknown_distance");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.memory.k = 0; }), "memory.k");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.threads = -2; }), "run.threads");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.threads = -1; }), "");  // auto
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.dist.world.master_port = 0; }), "dist.master_port");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.data.source = "imagenet"; }, &reason), "data.source");
  EXPECT_EQ(reason, "'imagenet' is not one of fashion_mnist, manifest, core50, mhri");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.descriptor.kind = "sift"; }), "descriptor.kind");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.data.core50.scenario = "nicv2_x"; }), "data.scenario");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.data.core50.scenario = "nicv2_196"; }), "");
  EXPECT_EQ(refused([](ExperimentSpec& s) {
              s.data.source = "core50";
              s.data.runs = {3, 3};
            }, &reason),
            "data.run");
  EXPECT_EQ(reason, "gives run 3 twice");
  EXPECT_EQ(refused([](ExperimentSpec& s) { s.seeds = 0; }), "seeds");
}

TEST(ExperimentSpec, EveryKeyHasHelpAndEveryNumberARange) {
  ExperimentSpec spec;
  std::size_t keys = 0;
  ile::experiment::for_each_key(spec, [&keys](const ile::experiment::Key& key, const auto& field) {
    using T = std::decay_t<decltype(field)>;
    ++keys;
    EXPECT_GT(std::string(key.help).size(), 10u) << key.path();
    if constexpr (std::is_arithmetic_v<T> && !std::is_same_v<T, bool>)
      EXPECT_TRUE(std::isfinite(key.bounds.low) && std::isfinite(key.bounds.high)) << key.path();
  });
  EXPECT_EQ(keys, nlohmann::json(spec).flatten().size());  // one key per value that results.json records
}

// What each key's Effect says decides what a resumed run, a finished run read back, `ile report`'s grouping and
// the ranks of one world compare (issue 29: one list, not one per caller).
TEST(ConfigDifferences, CompareWhatTheKeyListSaysChangesResults) {
  using ile::experiment::Compared;
  using ile::experiment::config_differences;
  ExperimentSpec spec;
  const nlohmann::json stored = spec;
  ExperimentSpec other = spec;
  other.memory.k = 3;
  other.output_dir = "elsewhere";
  other.checkpoint_every = 7;
  other.dist.world.world_size = 4;
  other.dist.world.master_port = 1;
  EXPECT_EQ(config_differences(stored, nlohmann::json(other), Compared::results),
            (std::vector<std::string>{"memory.k: 5 -> 3"}));
  EXPECT_TRUE(config_differences(stored, stored, Compared::results).empty());

  // Seeds change results but repetitions are one experiment; how ranks share the work matters only between them.
  ExperimentSpec repeated = spec;
  repeated.seed = 1;
  repeated.train.finetune.seed = 1;
  repeated.dist.mode = ile::experiment::DistSpec::Mode::jobs;
  EXPECT_EQ(config_differences(stored, nlohmann::json(repeated), Compared::results),
            (std::vector<std::string>{"train.seed: 0 -> 1", "run.seed: 0 -> 1"}));
  EXPECT_TRUE(config_differences(stored, nlohmann::json(repeated), Compared::beyond_seeds).empty());
  EXPECT_EQ(config_differences(stored, nlohmann::json(repeated), Compared::between_ranks),
            (std::vector<std::string>{"train.seed: 0 -> 1", "run.seed: 0 -> 1", "dist.mode: \"data\" -> \"jobs\""}));

  // SyncBatchNorm changes results: a training key now, on by default, dist.sync_batchnorm before, off where
  // not recorded (it was off by default then).
  EXPECT_TRUE(spec.train.finetune.sync_batchnorm);
  ExperimentSpec unsynced = spec;
  unsynced.train.finetune.sync_batchnorm = false;
  EXPECT_EQ(config_differences(stored, nlohmann::json(unsynced), Compared::between_ranks),
            (std::vector<std::string>{"train.sync_batchnorm: true -> false"}));
  nlohmann::json earlier = stored;
  earlier["train"].erase("sync_batchnorm");
  EXPECT_EQ(config_differences(earlier, stored, Compared::results),
            (std::vector<std::string>{"train.sync_batchnorm: false -> true"}))
      << "not recorded: it was off";
  EXPECT_TRUE(config_differences(earlier, nlohmann::json(unsynced), Compared::results).empty());
  earlier["dist"]["sync_batchnorm"] = true;
  EXPECT_TRUE(config_differences(earlier, stored, Compared::results).empty());
  ExperimentSpec read;
  ile::experiment::from_json(earlier, read);
  EXPECT_TRUE(read.train.finetune.sync_batchnorm);

  // Configs of the previous version recorded booleans as CLI11's text, 0 or 1; keys this ILE does not know count.
  nlohmann::json legacy = stored;
  legacy["train"]["augment"] = 0;
  EXPECT_TRUE(config_differences(legacy, stored, Compared::results).empty());
  legacy["train"]["augment"] = 1;
  EXPECT_EQ(config_differences(legacy, stored, Compared::results),
            (std::vector<std::string>{"train.augment: 1 -> false"}));
  legacy["memory"]["future"] = 2;
  EXPECT_EQ(config_differences(legacy, stored, Compared::results).back(), "memory.future: 2 -> absent");
}

TEST(ExperimentSpec, RepetitionsMoveEverySeedAndHaveTheirOwnFolders) {
  ExperimentSpec spec;
  spec.data.source = "core50";
  spec.data.runs = {3, 7};
  spec.seeds = 2;
  spec.seed = 10;
  const std::vector<ExperimentSpec> runs = ile::experiment::repetitions(spec);
  ASSERT_EQ(runs.size(), 4u);
  EXPECT_EQ(runs[1].data.runs, std::vector<int>{3});
  EXPECT_EQ(runs[1].seed, 11u);
  EXPECT_EQ(runs[1].train.finetune.seed, 1u);
  EXPECT_EQ(runs[1].data.fashion.seed, 1u);
  EXPECT_EQ(runs[2].data.runs, std::vector<int>{7});
  EXPECT_EQ(runs[2].seed, 10u);
  EXPECT_EQ(nlohmann::json(runs[2])["data"]["run"], 7);
  EXPECT_EQ(ile::experiment::repetition_name(spec, runs[3]), "run 7 seed 11");
  EXPECT_EQ(ile::experiment::seed_summary(runs[3]), "data.seed 1, train.seed 1, run.seed 11");
  EXPECT_EQ(ile::experiment::repetition_folder("out", spec, runs[3]), std::filesystem::path("out/run-7/seed-11"));
  ExperimentSpec one;
  EXPECT_EQ(ile::experiment::repetition_name(one, one), "");
  EXPECT_EQ(ile::experiment::repetition_folder("out", one, one), std::filesystem::path("out"));
}

TEST(ExperimentSpec, MissingDataKeysAreNamed) {
  ExperimentSpec spec;
  spec.data.source = "manifest";
  EXPECT_EQ(refused_key([&] { ile::experiment::load_stream(spec); }), "data.manifest");
  spec.data.source = "core50";
  EXPECT_EQ(refused_key([&] { ile::experiment::load_stream(spec); }), "data.root");
  spec.data.core50.root = "somewhere";
  EXPECT_EQ(refused_key([&] { ile::experiment::load_stream(spec); }), "data.filelists");
  spec.data.source = "mhri";
  EXPECT_EQ(refused_key([&] { ile::experiment::load_stream(spec); }), "data.source");
  spec.data.source = "fashion_mnist";
  EXPECT_EQ(refused_key([&] { ile::experiment::load_folds(spec); }), "data.source");
}

TEST(Pipeline, EachVariantAssemblesItsParts) {
  const ile::data::Stream stream = small_stream(2, 3);
  ExperimentSpec spec;
  spec.descriptor.kind = "raw";
  spec.memory.cap = 2;
  spec.train.offline_epochs = 7;

  spec.variant = Variant::parse("inc+d");
  ile::experiment::Pipeline capped = ile::experiment::build_pipeline(spec, stream, ile::dist::alone());
  EXPECT_EQ(capped.stream, &stream);  // learned as given, not copied
  EXPECT_EQ(capped.memory.cap, 2u);
  EXPECT_EQ(capped.updater, nullptr);
  EXPECT_EQ(capped.softmax, nullptr);

  spec.variant = Variant::parse("off");
  ile::experiment::Pipeline offline = ile::experiment::build_pipeline(spec, stream, ile::dist::alone());
  ASSERT_EQ(offline.stream->train_batches.size(), 1u);
  EXPECT_EQ(offline.stream->train_batches[0].size(), 12u);
  EXPECT_EQ(offline.memory.cap, 0u);

  spec.variant = Variant::parse("softmax");
  EXPECT_NE(ile::experiment::build_pipeline(spec, stream, ile::dist::alone()).softmax, nullptr);

  spec.variant = Variant::parse("inc+d+r");
  std::string reason;
  EXPECT_EQ(refused_key([&] { ile::experiment::build_pipeline(spec, stream, ile::dist::alone()); }, &reason), "learner.variant");
  EXPECT_NE(reason.find("descriptor.kind must be a CNN"), std::string::npos) << reason;

  spec.descriptor.kind = "mobilenet_v2";
  spec.descriptor.encoder.input_size = 32;
  spec.variant = Variant::parse("off+r");
  const ile::experiment::Pipeline retrained = ile::experiment::build_pipeline(spec, stream, ile::dist::alone());
  EXPECT_NE(retrained.updater, nullptr);
  EXPECT_EQ(retrained.finetune.head_epochs, 0);  // off+r is one phase over all data
  EXPECT_EQ(retrained.finetune.all_epochs, 7);
  EXPECT_NEAR(ile::experiment::network_mb(retrained), 3.5e6 * 4 / 1e6, 1.0);  // MobileNetV2's ~3.5M parameters
}

TEST(Pipeline, LearnsTheStreamItWasGiven) {
  const ile::data::Stream stream = small_stream(2, 3);
  ExperimentSpec spec;
  spec.descriptor.kind = "raw";
  spec.variant = Variant::parse("inc");
  ile::experiment::Pipeline p = ile::experiment::build_pipeline(spec, stream, ile::dist::alone());
  const ile::eval::RunRecord record =
      ile::eval::run_stream(*p.stream, *p.learner, nullptr, ile::experiment::test_schedule(spec));
  ASSERT_EQ(record.steps.size(), 2u);
  EXPECT_EQ(record.steps.back().clusters, 12u);  // every view is a cluster of its label
  EXPECT_DOUBLE_EQ(record.steps.back().evaluation.accuracy, 1.0);  // the test views are training views
}

}  // namespace
