// End to end: the `ile` binary on a small generated manifest dataset.
#include "cli/ile_command.h"
#include "ile/runtime/threads.h"
#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <array>
#include <cstdio>
#include <fstream>
#include <random>
#include <sstream>
#include <algorithm>
#include <chrono>
#include <thread>

#include <signal.h>
#include <sys/wait.h>

namespace {

namespace fs = std::filesystem;
using ile::TempDir;
using ile::testing::read_text;
using ile::testing::Command;
using ile::testing::read_json;
using ile::testing::run_ile;
using ile::testing::run_ile_on_terminal;

class RunCommand : public ::testing::Test {
 protected:
  // Three colour classes of noisy 24x24 patches; batch 0 brings red and green, batch 1 blue.
  void SetUp() override {
    std::filesystem::create_directories(dir / "images");
    std::mt19937 random(1);
    std::normal_distribution<double> noise(0, 20);
    const std::vector<std::pair<std::string, cv::Scalar>> classes = {
        {"red", {40, 40, 200}}, {"green", {40, 200, 40}}, {"blue", {200, 40, 40}}};
    std::ofstream csv(dir / "manifest.csv");
    csv << "path,label,split,batch\n";
    for (std::size_t c = 0; c < classes.size(); ++c)
      for (int i = 0; i < 8; ++i) {
        cv::Mat image(24, 24, CV_8UC3, classes[c].second);
        cv::Mat jitter(image.size(), CV_16SC3);
        cv::randn(jitter, 0, 25);
        image.convertTo(image, CV_16SC3);
        image += jitter;
        image.convertTo(image, CV_8UC3);
        const std::string name = "images/" + classes[c].first + std::to_string(i) + ".png";
        cv::imwrite((dir / name).string(), image);
        const bool test = i >= 6;
        csv << name << ',' << classes[c].first << ',' << (test ? "test" : "train") << ',' << (c == 2 ? 1 : 0)
            << '\n';
      }
  }
  ile::TempDir scratch_{"ile-test-run"};
  const std::filesystem::path& dir = scratch_.path();
};

}  // namespace

TEST_F(RunCommand, LearnsAManifestStreamAndWritesResults) {
  const auto out = dir / "out";
  const Command command = run_ile("run --data.source manifest --data.manifest " + (dir / "manifest.csv").string() +
                                  " --descriptor.kind hc_rgb --memory.metric bhattacharyya --memory.cap 3"
                                  " --output.dir " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json results = read_json(out / "results.json");
  EXPECT_EQ(results["config"]["memory"]["cap"], 3);
  EXPECT_EQ(results["config"]["descriptor"]["kind"], "hc_rgb");
  ASSERT_EQ(results["steps"].size(), 2u);
  EXPECT_EQ(results["steps"][0]["seen_labels"], 2);
  EXPECT_EQ(results["steps"][0]["seen_samples"], 12);
  EXPECT_EQ(results["steps"][0]["clusters"], 6);
  EXPECT_EQ(results["steps"][1]["clusters"], 9);
  EXPECT_EQ(results["steps"][1]["tested"], 6);
  // Colour histograms separate pure colours: two of three test classes known after batch 0, all after batch 1.
  EXPECT_NEAR(results["steps"][0]["accuracy"].get<double>(), 4.0 / 6.0, 1e-9);
  EXPECT_DOUBLE_EQ(results["final"]["accuracy"].get<double>(), 1.0);
  // 9 views of 24x24x3 bytes plus 9 centroids of 24 floats.
  EXPECT_EQ(results["final"]["stored_bytes"], 9 * 24 * 24 * 3 + 9 * 24 * 4);
  // Batch 1 teaches two classes, batch 2 the third; nothing is forgotten.
  ASSERT_EQ(results["steps"][0]["per_experience"].size(), 1u);
  EXPECT_EQ(results["steps"][0]["per_experience"][0]["tested"], 4);
  EXPECT_DOUBLE_EQ(results["steps"][0]["seen_accuracy"].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(results["final"]["average_accuracy"].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(results["final"]["forgetting"].get<double>(), 0.0);
  EXPECT_DOUBLE_EQ(results["final"]["bwt"].get<double>(), 0.0);
  EXPECT_EQ(results["final"]["confusion"]["counts"].size(), 3u);
  for (const char* file : {"steps.csv", "accuracy.png", "accuracy_matrix.csv", "accuracy_matrix.png", "confusion.csv",
                           "confusion.png", "per_class.png"})
    EXPECT_TRUE(std::filesystem::exists(out / file)) << file;
}

TEST_F(RunCommand, ReadsATomlConfigAndTheCommandLineOverridesIt) {
  const auto out = dir / "out";
  std::ofstream(dir / "run.toml") << "[data]\nsource = \"manifest\"\nmanifest = \"" << (dir / "manifest.csv").string()
                                  << "\"\n[descriptor]\nkind = \"hc_rgb\"\n[memory]\ncap = 2\nk = 1\n"
                                  << "[output]\ndir = \"" << out.string() << "\"\n";
  const Command command = run_ile("run --config " + (dir / "run.toml").string() + " --memory.cap 4");
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json results = read_json(out / "results.json");
  EXPECT_EQ(results["config"]["memory"]["cap"], 4);
  EXPECT_EQ(results["config"]["memory"]["k"], 1);
  EXPECT_EQ(results["final"]["clusters"], 12);
}

TEST_F(RunCommand, AnUnknownConfigKeyIsRejected) {
  std::ofstream(dir / "bad.toml") << "[memory]\ncapp = 2\n";
  const Command command = run_ile("run --config " + (dir / "bad.toml").string());
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find((dir / "bad.toml").string() + ":2:8: unknown key memory.capp for `ile run`"),
            std::string::npos)
      << command.output;
  // The keys of `bench core50` are its own, --config given after it as after `run`.
  const Command core50 = run_ile("bench core50 --config " + (dir / "bad.toml").string());
  EXPECT_NE(core50.status, 0);
  EXPECT_NE(core50.output.find("unknown key memory.capp for `ile bench core50`"), std::string::npos) << core50.output;
  // A key an earlier ILE had elsewhere is named by its new place.
  std::ofstream(dir / "renamed.toml") << "[dist]\nsync_batchnorm = true\n";
  const Command renamed = run_ile("run --config " + (dir / "renamed.toml").string());
  EXPECT_NE(renamed.status, 0);
  EXPECT_NE(renamed.output.find((dir / "renamed.toml").string() +
                                ":2:18: dist.sync_batchnorm is now train.sync_batchnorm"),
            std::string::npos)
      << renamed.output;
}

// The rules between keys see the config file's values, not only the flags': CLI11 applies the file after it
// has parsed the subcommand's flags.
TEST_F(RunCommand, RulesBetweenKeysSeeTheConfigFile) {
  std::ofstream(dir / "manifest.toml") << "[data]\nsource = \"manifest\"\n";
  const Command runs = run_ile("run --config " + (dir / "manifest.toml").string() + " --data.run 0-1 --output.dir " +
                               (dir / "runs").string());
  EXPECT_NE(runs.status, 0);
  EXPECT_NE(runs.output.find("--data.run: several runs are CORe50's, and data.source is manifest"), std::string::npos)
      << runs.output;
  std::ofstream(dir / "utf8.toml") << "[data]\nclass_names = \"names\xff.txt\"\n";
  const Command text = run_ile("run --config " + (dir / "utf8.toml").string() + " --output.dir " +
                               (dir / "utf8").string());
  EXPECT_NE(text.status, 0);
  EXPECT_FALSE(std::filesystem::exists(dir / "utf8")) << text.output;
}

TEST_F(RunCommand, ASettingThatIsNotUtf8IsRefusedBeforeTheRun) {
  const Command command = run_ile("run --data.source manifest --data.manifest " + (dir / "manifest.csv").string() +
                                  " --descriptor.kind hc_rgb --output.dir \"" + (dir / "out").string() +
                                  "$(printf '\\377')\"");
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("--output.dir: is not valid UTF-8"), std::string::npos) << command.output;
  EXPECT_EQ(command.output.find("step 1"), std::string::npos) << "refused before learning: " << command.output;
}

TEST_F(RunCommand, AFailedRunNamesTheLineAndLeavesNoResults) {
  const auto out = dir / "out";
  std::ofstream(dir / "manifest.csv", std::ios::app) << "images/nowhere.png,red,train,0\n";
  const Command command = run_ile("run --data.source manifest --data.manifest " + (dir / "manifest.csv").string() +
                                  " --output.dir " + out.string());
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("manifest.csv:26"), std::string::npos) << command.output;
  EXPECT_FALSE(std::filesystem::exists(out / "results.json"));
}

// Every value is checked when the command starts, naming the key: nothing runs on a count of -1 (once "all"),
// a negative learning rate or a NaN momentum (once a LibTorch backtrace at the first finetune).
TEST_F(RunCommand, OutOfRangeValuesAreRefusedNamingTheKey) {
  const std::string run = "run --descriptor.kind raw --output.dir " + (dir / "out").string();
  for (const std::string& bad :
       {"--data.train_per_class -1", "--data.train_per_class 18446744073709551616", "--train.all_lr -0.1",
        "--train.head_lr 0", "--train.momentum nan", "--train.momentum 1", "--train.weight_decay -1",
        "--memory.k 0", "--memory.k 2.5", "--memory.unknown_distance inf", "--run.threads -2"}) {
    const Command command = run_ile(run + " " + bad);
    EXPECT_NE(command.status, 0) << bad;
    const std::string key = bad.substr(2, bad.find(' ') - 2);
    EXPECT_NE(command.output.find(key), std::string::npos) << bad << ": " << command.output;
    EXPECT_EQ(command.output.find("step 1/"), std::string::npos) << bad << " ran: " << command.output;
  }
  EXPECT_FALSE(std::filesystem::exists(dir / "out" / "results.json"));
}

// A run whose descriptors cannot fit in memory is refused before it learns, with the estimate and the keys that
// size it (issue 30): HOG at 4096 px is 9.4 million floats a view, for each of Fashion-MNIST's 10,000 test images.
TEST_F(RunCommand, ARunThatCannotFitInMemoryIsRefusedBeforeItLearns) {
  const Command command = run_ile("run --descriptor.size 4096 --data.train_per_class 2 --output.dir " +
                                  (dir / "huge").string());
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("descriptor.size: the run would need about "), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("9400356 floats a view"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("lower descriptor.size (now 4096)"), std::string::npos) << command.output;
  EXPECT_EQ(command.output.find("step 1/"), std::string::npos) << command.output;
  EXPECT_FALSE(std::filesystem::exists(dir / "huge" / "results.json"));
  // --overwrite removes the earlier run only once the new one is known to fit.
  ASSERT_EQ(run_ile("run --descriptor.kind raw --data.train_per_class 2 --data.test_per_class 2 --output.dir " +
                    (dir / "huge").string())
                .status,
            0);
  const Command overwrite = run_ile("run --descriptor.size 4096 --data.train_per_class 2 --overwrite --output.dir " +
                                    (dir / "huge").string());
  EXPECT_NE(overwrite.status, 0);
  EXPECT_TRUE(std::filesystem::exists(dir / "huge" / "results.json")) << overwrite.output;
}

// memory.cap = 0 means unlimited, as bench step's --cap does.
TEST_F(RunCommand, AZeroCapMeansUnlimited) {
  const auto out = dir / "out";
  const Command command = run_ile("run --data.source manifest --data.manifest " + (dir / "manifest.csv").string() +
                                  " --descriptor.kind hc_rgb --learner.variant inc+d --memory.cap 0 --output.dir " +
                                  out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_EQ(read_json(out / "results.json")["final"]["clusters"], 18);
}

// Config files are TOML (toml++): a key without a value or a table given twice is an error at file:line:column;
// a UTF-8 byte order mark is fine.
TEST_F(RunCommand, ConfigFileErrorsGiveFileLineAndColumn) {
  const auto expect_config_error = [&](const std::string& text, const std::string& fragment) {
    std::ofstream(dir / "bad.toml", std::ios::binary) << text;
    const Command command = run_ile("run --config " + (dir / "bad.toml").string());
    EXPECT_NE(command.status, 0) << text;
    EXPECT_NE(command.output.find(fragment), std::string::npos) << text << ": " << command.output;
  };
  expect_config_error("[run]\nseed =\n", "bad.toml:2:");
  expect_config_error("[memory]\ncap = 2\n[data]\nsource = \"manifest\"\n[memory]\nk = 1\n", "bad.toml:5:");
  expect_config_error("[memory]\ncap = 2\ncap = 3\n", "bad.toml:3:");
  expect_config_error("seed = 1\n", "must be a [section]");
  expect_config_error("\xC2\xA1\n", "bad.toml:1:");  // found by fuzzing: toml++ took it for white space
  // A value of another TOML type than the key's is named at its place, not read from its text (issue 30).
  expect_config_error("[memory]\nk = \"3\"\n", "bad.toml:2:5: memory.k takes a number, not the string \"3\"");
  expect_config_error("[data]\nrun = [0, 3]\n", "bad.toml:2:7: data.run takes one value, not an array");
  expect_config_error("[train]\naugment = 1\n", "bad.toml:2:11: train.augment takes true or false");
  expect_config_error("[train]\nhead_epochs = 2.5\n", "bad.toml:2:15: train.head_epochs takes a whole number");

  const auto out = dir / "out";
  std::ofstream(dir / "bom.toml", std::ios::binary)
      << "\xEF\xBB\xBF[data]\nsource = \"manifest\"\nmanifest = \"" << (dir / "manifest.csv").string()
      << "\"\n[descriptor]\nkind = \"hc_rgb\"\n[output]\ndir = \"" << out.string() << "\"\n";
  const Command command = run_ile("run --config " + (dir / "bom.toml").string());
  ASSERT_EQ(command.status, 0) << command.output;
}

TEST(InfoCommand, ReportsThreadsAndTheLoadedBlas) {
  const Command command = run_ile("info --threads 2");
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("compute threads 2"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("blas /"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("libtorch 1."), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("onednn available, kernels for "), std::string::npos) << command.output;
}

// ile bounds OpenMP's spinning by itself (it starts itself again with GOMP_SPINCOUNT set, which libgomp reads as
// it loads) and spins less under load; a wait setting in the environment is the user's and is kept.
TEST(InfoCommand, RunsUnderBoundedOpenMpSpinningUnlessTheUserSetsTheWait) {
  const Command bounded = run_ile("info");
  ASSERT_EQ(bounded.status, 0) << bounded.output;
  EXPECT_NE(bounded.output.find("OpenMP wait GOMP_SPINCOUNT=" + std::to_string(ile::runtime::kSpinCount) + ", " +
                                std::to_string(ile::runtime::kShortSpinCount) +
                                " spins while other processes take the cores\n"),
            std::string::npos)
      << bounded.output;
  const Command passive = run_ile("info", "OMP_WAIT_POLICY=PASSIVE");
  ASSERT_EQ(passive.status, 0) << passive.output;
  EXPECT_NE(passive.output.find("OpenMP wait OMP_WAIT_POLICY=PASSIVE\n"), std::string::npos) << passive.output;
  // What libgomp read: the environment the kernel gave the running process (a busy loop of the bench's).
  TempDir dir("ile-test-run");
  const pid_t pid = ile::testing::start_ile("bench contention --competitor spin", dir.path() / "log.txt");
  std::string environment;
  for (int look = 0; look < 100 && environment.find("GOMP_SPINCOUNT=") == std::string::npos; ++look) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    environment = read_text(fs::path("/proc") / std::to_string(pid) / "environ");
  }
  kill(pid, SIGKILL);
  waitpid(pid, nullptr, 0);
  EXPECT_NE(environment.find(std::string("GOMP_SPINCOUNT=") + std::to_string(ile::runtime::kSpinCount) + '\0'),
            std::string::npos);
}

// oneDNN's kernels, and so the last bits of results, depend on the ISA: info and results.json name it, and
// DNNL_MAX_CPU_ISA caps it (what the -avx2 CTest passes rely on).
TEST_F(RunCommand, InfoAndResultsNameTheOneDnnIsa) {
  const Command capped = run_ile("info", "DNNL_MAX_CPU_ISA=AVX2");
  ASSERT_EQ(capped.status, 0) << capped.output;
  EXPECT_NE(capped.output.find("kernels for avx2\n"), std::string::npos) << capped.output;
  const auto out = dir / "out";
  const Command run = run_ile("run --data.source manifest --data.manifest " + (dir / "manifest.csv").string() +
                                  " --descriptor.kind hc_rgb --output.dir " + out.string(),
                              "DNNL_MAX_CPU_ISA=AVX2");
  ASSERT_EQ(run.status, 0) << run.output;
  EXPECT_EQ(read_json(out / "results.json")["runtime"]["onednn_isa"], "avx2");
}

TEST_F(RunCommand, BuildsAnOrbVocabularyAndLearnsWithBowOrb) {
  // The vocabulary comes from other images than the stream's, as in the thesis.
  const auto vocabulary_images = dir / "vocabulary-images";
  std::filesystem::create_directories(vocabulary_images);
  cv::RNG random(5);
  for (int i = 0; i < 6; ++i) {
    cv::Mat image(128, 128, CV_8UC3, cv::Scalar::all(128));
    for (int r = 0; r < 30; ++r)
      cv::rectangle(image, cv::Rect(random.uniform(0, 110), random.uniform(0, 110), 16, 16),
                    cv::Scalar::all(random.uniform(0, 255)), cv::FILLED);
    cv::imwrite((vocabulary_images / ("v" + std::to_string(i) + ".png")).string(), image);
  }
  const auto vocabulary = dir / "orb.yml";
  const Command build = run_ile("vocab build --images " + vocabulary_images.string() + " --words 16 --out " +
                                vocabulary.string());
  ASSERT_EQ(build.status, 0) << build.output;
  const auto out = dir / "out";
  const Command command = run_ile("run --data.source manifest --data.manifest " + (dir / "manifest.csv").string() +
                                  " --descriptor.kind bow_orb --descriptor.size 64 --descriptor.vocabulary " +
                                  vocabulary.string() + " --memory.metric bhattacharyya --output.dir " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json results = read_json(out / "results.json");
  EXPECT_EQ(results["final"]["clusters"], 18);
  EXPECT_EQ(results["config"]["descriptor"]["kind"], "bow_orb");
}

TEST_F(RunCommand, VariantsDecideMemoryCapAndOfflineLearning) {
  const std::string manifest = " --data.source manifest --data.manifest " + (dir / "manifest.csv").string() +
                               " --descriptor.kind hc_rgb --memory.cap 2 --output.dir ";
  Command command = run_ile("run --learner.variant inc" + manifest + (dir / "inc").string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_EQ(read_json(dir / "inc" / "results.json")["final"]["clusters"], 18);  // inc ignores the cap

  command = run_ile("run --learner.variant inc+d" + manifest + (dir / "incd").string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_EQ(read_json(dir / "incd" / "results.json")["final"]["clusters"], 6);

  command = run_ile("run --learner.variant off" + manifest + (dir / "off").string());
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json off = read_json(dir / "off" / "results.json");
  EXPECT_EQ(off["steps"].size(), 1u);
  EXPECT_EQ(off["final"]["clusters"], 18);
  EXPECT_EQ(off["final"]["seen_labels"], 3);

  command = run_ile("run --learner.variant inc+r" + manifest + (dir / "incr").string());
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("descriptor.kind must be a CNN"), std::string::npos) << command.output;
}

namespace {

// A tiny MobileNetV2 setting: 32 px, one epoch per phase.
std::string tiny_cnn(const std::filesystem::path& manifest) {
  return " --data.source manifest --data.manifest " + manifest.string() +
         " --descriptor.kind mobilenet_v2 --encoder.input_size 32 --memory.cap 4 --memory.metric cosine"
         " --train.head_epochs 1 --train.all_epochs 1 --train.offline_epochs 1 --train.batch_size 4";
}

}  // namespace

TEST_F(RunCommand, AblateWritesTheThesisTablesAndPictures) {
  const auto out = dir / "ablation";
  const Command command =
      run_ile("ablate --variants off,inc,inc+d,inc+r,inc+d+r,off+r" + tiny_cnn(dir / "manifest.csv") +
              " --output.dir " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  for (const char* file : {"ablation.md", "ablation.csv", "accuracy.png", "time.png"})
    EXPECT_TRUE(std::filesystem::exists(out / file)) << file;
  std::ifstream csv(out / "ablation.csv");
  std::string header, line;
  std::getline(csv, header);
  EXPECT_EQ(header,
            "variant,runs,accuracy,std,forgetting,forgetting_std,bwt,bwt_std,train_seconds,test_seconds,stored_mb,"
            "network_mb,peak_rss_mb");
  std::vector<std::string> variants;
  while (std::getline(csv, line)) variants.push_back(line.substr(0, line.find(',')));
  EXPECT_EQ(variants, (std::vector<std::string>{"off", "inc", "inc+d", "inc+r", "inc+d+r", "off+r"}));
  const nlohmann::json incdr = read_json(out / "inc+d+r" / "results.json");
  EXPECT_EQ(incdr["config"]["learner"]["variant"], "inc+d+r");
  EXPECT_EQ(incdr["final"]["clusters"], 12);
  EXPECT_GT(incdr["steps"][0]["seconds"]["update"].get<double>(), 0.0);
  EXPECT_NEAR(incdr["memory"]["network_mb"].get<double>(), (3504872 - 1000 * 1281 + 3 * 1281) * 4 / 1e6, 1e-3);
  EXPECT_GT(incdr["memory"]["peak_rss_mb"].get<double>(), 10.0);
  const nlohmann::json inc = read_json(out / "inc" / "results.json");
  EXPECT_DOUBLE_EQ(inc["steps"][0]["seconds"]["update"].get<double>(), 0.0);
}

TEST_F(RunCommand, ForgettingComparesThreeRetrainingSources) {
  const auto out = dir / "forgetting";
  const Command command = run_ile("forgetting" + tiny_cnn(dir / "manifest.csv") + " --output.dir " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_TRUE(std::filesystem::exists(out / "forgetting.png"));
  std::ifstream md(out / "forgetting.md");
  const std::string table{std::istreambuf_iterator<char>(md), {}};
  for (const char* row : {"| new data only |", "| selection (inc+d+r) |", "| all data (inc+r) |"})
    EXPECT_NE(table.find(row), std::string::npos) << table;
}

TEST_F(RunCommand, TheSoftmaxBaselineKeepsNoViews) {
  const auto out = dir / "softmax";
  const Command command = run_ile("run --learner.variant softmax --data.source manifest --data.manifest " +
                                  (dir / "manifest.csv").string() +
                                  " --descriptor.kind hc_rgb --train.head_epochs 50 --train.head_lr 0.5 --output.dir " +
                                  out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json results = read_json(out / "results.json");
  EXPECT_EQ(results["final"]["clusters"], 0);
  EXPECT_EQ(results["final"]["stored_bytes"], 0);
  // Pure colours are linearly separable: batch 0 teaches red and green (4 of 6 test views), batch 1 blue.
  EXPECT_NEAR(results["steps"][0]["accuracy"].get<double>(), 4.0 / 6.0, 1e-9);
  EXPECT_GE(results["final"]["accuracy"].get<double>(), 2.0 / 6.0);
}

TEST_F(RunCommand, EmbedWritesOneRowPerImageLikeTheRunDescribesIt) {
  const auto csv = dir / "embeddings.csv";
  const std::string images = (dir / "images" / "red0.png").string() + " " + (dir / "images" / "blue1.png").string();
  const Command command = run_ile("embed --arch mobilenet_v2 --size 32 --out " + csv.string() + " " + images);
  ASSERT_EQ(command.status, 0) << command.output;
  std::ifstream in(csv);
  std::vector<std::vector<std::string>> rows;  // after the header path,e0,...,e1279
  std::string header;
  std::getline(in, header);
  EXPECT_EQ(header.rfind("path,e0,e1,", 0), 0u) << header.substr(0, 40);
  EXPECT_EQ(header.substr(header.size() - 7), ",e1279\r");
  for (std::string line; std::getline(in, line);) {
    ASSERT_EQ(line.back(), '\r') << "rows end in CRLF";
    line.pop_back();
    std::vector<std::string> fields;
    std::stringstream stream(line);
    for (std::string field; std::getline(stream, field, ',');) fields.push_back(field);
    rows.push_back(fields);
  }
  ASSERT_EQ(rows.size(), 2u);
  EXPECT_EQ(rows[0][0], (dir / "images" / "red0.png").string());
  ASSERT_EQ(rows[1].size(), 1u + 1280u);
  double norm = 0;
  for (std::size_t i = 1; i < rows[1].size(); ++i) norm += std::stod(rows[1][i]) * std::stod(rows[1][i]);
  EXPECT_NEAR(norm, 1.0, 1e-4) << "embeddings are L2-normalised by default";

  const auto manifest_csv = dir / "manifest-embeddings.csv";
  const Command manifest = run_ile("embed --arch mobilenet_v2 --size 32 --manifest " + (dir / "manifest.csv").string() +
                                   " --out " + manifest_csv.string());
  ASSERT_EQ(manifest.status, 0) << manifest.output;
  std::ifstream all(manifest_csv);
  EXPECT_EQ(std::count(std::istreambuf_iterator<char>(all), {}, '\n'), 1 + 24);
}

namespace {

std::vector<std::string> csv_lines(const std::filesystem::path& file) {
  std::ifstream in(file);
  std::vector<std::string> lines;
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

}  // namespace

TEST_F(RunCommand, SeedsGiveEachVariantItsStdAndReportRebuildsTheTable) {
  const auto out = dir / "ablation";
  const Command command = run_ile("ablate --variants inc,inc+d+r --seeds 2" + tiny_cnn(dir / "manifest.csv") +
                                  " --output.dir " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json second = read_json(out / "inc+d+r" / "seed-1" / "results.json");
  EXPECT_EQ(second["config"]["run"]["seed"], 1);
  EXPECT_EQ(second["config"]["train"]["seed"], 1);
  EXPECT_EQ(second["config"]["data"]["seed"], 1);
  EXPECT_TRUE(std::filesystem::exists(out / "inc" / "seed-0" / "results.json"));
  const std::vector<std::string> ablation = csv_lines(out / "ablation.csv");
  ASSERT_EQ(ablation.size(), 3u);
  EXPECT_EQ(ablation[0].substr(0, 25), "variant,runs,accuracy,std");
  // A seed moves the CNN's random init, so the finetuned variant's accuracy has a spread.
  EXPECT_EQ(ablation[2].rfind("inc+d+r,2,", 0), 0u) << ablation[2];
  const std::string after_accuracy = ablation[2].substr(ablation[2].find(',', 10) + 1);
  EXPECT_NE(after_accuracy.substr(0, after_accuracy.find(',')), "") << ablation[2];

  const auto report = dir / "report";
  const Command reported = run_ile("report " + out.string() + " --out " + report.string());
  ASSERT_EQ(reported.status, 0) << reported.output;
  EXPECT_TRUE(std::filesystem::exists(report / "report.png"));
  const std::vector<std::string> rows = csv_lines(report / "report.csv");
  ASSERT_EQ(rows.size(), ablation.size());
  for (std::size_t i = 1; i < rows.size(); ++i)  // the same figures; rows are named by folder instead
    EXPECT_EQ(rows[i].substr(rows[i].find(',')), ablation[i].substr(ablation[i].find(','))) << rows[i];
  EXPECT_EQ(rows[1].substr(0, rows[1].find(',')), (out / "inc").string());

  // A run below two of the folders given counts once; a report into the runs it reads is refused.
  const Command overlapping =
      run_ile("report " + out.string() + " " + (out / "inc").string() + " --out " + report.string());
  ASSERT_EQ(overlapping.status, 0) << overlapping.output;
  EXPECT_EQ(csv_lines(report / "report.csv"), rows);
  const Command into_runs = run_ile("report " + out.string() + " --out " + (out / "report").string() + " --force");
  EXPECT_NE(into_runs.status, 0);
  EXPECT_NE(into_runs.output.find("overlaps the runs folder"), std::string::npos) << into_runs.output;
}

TEST_F(RunCommand, ASeededRunResumesTheSeedsThatDidNotFinish) {
  const auto out = dir / "seeds";
  const std::string arguments = "run" + tiny_cnn(dir / "manifest.csv") + " --learner.variant inc+d+r --seeds 2";
  const Command first = run_ile(arguments + " --output.dir " + out.string());
  ASSERT_EQ(first.status, 0) << first.output;
  const std::vector<std::string> before = csv_lines(out / "seeds.csv");
  ASSERT_EQ(before.size(), 2u);
  EXPECT_EQ(before[1].rfind("inc+d+r,2,", 0), 0u) << before[1];
  std::filesystem::remove(out / "seed-1" / "results.json");  // as if killed after its last checkpoint

  const Command again = run_ile(arguments + " --output.dir " + out.string());
  EXPECT_NE(again.status, 0);
  EXPECT_NE(again.output.find("give --resume " + out.string() + " to continue it"), std::string::npos)
      << again.output;
  const Command resumed = run_ile(arguments + " --resume " + out.string());
  ASSERT_EQ(resumed.status, 0) << resumed.output;
  EXPECT_NE(resumed.output.find("job 1/2: seed 0: finished earlier"), std::string::npos) << resumed.output;
  EXPECT_NE(resumed.output.find("resuming from " + (out / "seed-1" / "checkpoints").string()), std::string::npos)
      << resumed.output;
  const Command changed = run_ile(arguments + " --memory.k 3 --resume " + out.string());
  EXPECT_NE(changed.status, 0);
  EXPECT_NE(changed.output.find((out / "seed-0" / "results.json").string() + ": it ran another config"),
            std::string::npos)
      << changed.output;
  EXPECT_NE(changed.output.find("memory.k: 5 -> 3"), std::string::npos) << changed.output;
  const Command beyond = run_ile(arguments + " --run.seed 4294967295 --output.dir " + (dir / "beyond").string());
  EXPECT_NE(beyond.status, 0);
  EXPECT_NE(beyond.output.find("would move run.seed 4294967295 beyond 4294967295"), std::string::npos)
      << beyond.output;
  EXPECT_FALSE(std::filesystem::exists(dir / "beyond"));
  const std::vector<std::string> after = csv_lines(out / "seeds.csv");
  ASSERT_EQ(after.size(), 2u);
  // Accuracy, its std, forgetting and BWT are exact after a resume; times and RSS are not.
  const auto figures = [](const std::string& row) {
    std::size_t end = 0;
    for (int field = 0; field < 8; ++field) end = row.find(',', end) + 1;
    return row.substr(0, end);
  };
  EXPECT_EQ(figures(after[1]), figures(before[1]));
}

// On a terminal (util-linux `script` gives one) a run shows a progress line rewritten in place; --quiet and a
// run shorter than 30 s without a terminal show none.
TEST_F(RunCommand, ATerminalSeesTheProgressLineAndQuietSilencesIt) {
  const std::string arguments = "run" + tiny_cnn(dir / "manifest.csv") + " --learner.variant inc+d+r --checkpoint.every 0";
  for (const bool quiet : {false, true}) {
    const std::string out = (dir / (quiet ? "quiet" : "shown")).string();
    const Command shown = run_ile_on_terminal(arguments + " --output.dir " + out + (quiet ? " --quiet" : ""));
    const std::string& output = shown.output;
    ASSERT_EQ(shown.status, 0) << output;
    if (quiet) {
      EXPECT_EQ(output.find("ETA"), std::string::npos) << output;
    } else {
      EXPECT_NE(output.find("\r\033[Kinc+d+r step 1/2 describe: 0/"), std::string::npos) << output;
      EXPECT_NE(output.find("\r\033[Kinc+d+r step 2/2 phase 2 epoch 1/1: 0/"), std::string::npos) << output;
      EXPECT_NE(output.find("; ETA phase "), std::string::npos) << output;
    }
  }
  const Command packed = run_ile_on_terminal("data pack --root " + (dir / "images").string() + " --out " +
                                             (dir / "images.h5").string());
  ASSERT_EQ(packed.status, 0) << packed.output;
  EXPECT_NE(packed.output.find("\r\033[Kpacked 1/24 (4%)"), std::string::npos) << packed.output;
  const Command logged = run_ile("run" + tiny_cnn(dir / "manifest.csv") + " --output.dir " + (dir / "log").string());
  ASSERT_EQ(logged.status, 0) << logged.output;
  EXPECT_EQ(logged.output.find("ETA"), std::string::npos) << logged.output;
}
