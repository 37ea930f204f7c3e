// A bundle exported with its views retrains itself: Recognizer::retrain runs the learner's finetune (same views,
// settings, epochs run and generator, so the same network), re-embeds the memory, swaps the model while classify
// and teach go on, saves it, and can be cancelled; `ile export --with-views` and `ile retrain`.
#include "cli/ile_command.h"
#include "support.h"
#include "ile/data/temp_dir.h"
#include "ile/io/bundle.h"
#include "ile/io/checkpoint.h"
#include "ile/io/recognizer.h"
#include "ile/learner/learner.h"
#include "ile/runtime/threads.h"

#include <ATen/Parallel.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <torch/torch.h>

#include <algorithm>
#include <atomic>
#include <future>
#include <fstream>
#include <thread>

namespace {

namespace fs = std::filesystem;
using ile::testing::run_ile;

nlohmann::json manifest_of(const fs::path& bundle) {
  std::ifstream in(bundle / "manifest.json");
  return nlohmann::json::parse(in);
}

// A ResNet50 at 32 px that finetuned after each of its 2 batches (one epoch per phase, a phase-2 rate that moves
// it), exported with views. (A MobileNetV2 this small collapses its embedding when finetuned: every distance is 0,
// and equal predictions would prove nothing; a VGG16 is 550 MB a copy.)
class Retrain : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    ile::runtime::configure_allocator();  // as ile does: the encoder's copies page-fault otherwise
    dir_ = new ile::TempDir("ile-test-retrain");
    const fs::path run = dir_->path() / "run";
    const auto trained = run_ile(
        "run --data.train_per_class 10 --data.test_per_class 10 --data.classes_per_batch 5"
        " --descriptor.kind resnet50 --encoder.input_size 32 --learner.variant inc+d+r --memory.cap 2"
        " --train.head_epochs 1 --train.all_epochs 1 --train.all_lr 0.001 --output.dir " + run.string());
    ASSERT_EQ(trained.status, 0) << trained.output;
    const auto exported = run_ile("export --with-views --checkpoint " + checkpoint().string() + " --out " +
                                  (dir_->path() / "bundle").string());
    ASSERT_EQ(exported.status, 0) << exported.output;
  }
  static void TearDownTestSuite() { delete dir_; }

  static fs::path checkpoint() { return dir_->path() / "run" / "checkpoints" / "step-000002.h5"; }
  // A fresh copy of the exported bundle, for a test to change.
  fs::path bundle(const std::string& name) {
    const fs::path copy = dir_->path() / name;
    fs::copy(dir_->path() / "bundle", copy);
    return copy;
  }

  static ile::TempDir* dir_;
};
ile::TempDir* Retrain::dir_ = nullptr;

// The learner of the checkpoint after one more step on an empty batch, which finetunes on the stored views and
// re-embeds them (Learner::learn): its predictions of `images`.
std::vector<ile::memory::Prediction> learner_after_finetune(const fs::path& checkpoint, const std::vector<cv::Mat>& images,
                                                           ile::train::FinetuneConfig& config) {
  const ile::io::Checkpoint c = ile::io::read_checkpoint(checkpoint);
  const auto descriptor = ile::descriptors::make_descriptor(ile::io::descriptor_config_from(c.config));
  auto& encoder = dynamic_cast<ile::descriptors::EncoderDescriptor&>(*descriptor);
  config = ile::io::finetune_config_from(c.config);
  ile::train::TwoPhaseFinetuner finetuner(encoder, config);
  ile::learner::Learner learner(*descriptor, ile::io::memory_config_from(c.config, c.variant), &finetuner);
  ile::io::restore_checkpoint(c, learner, &finetuner);
  const ile::learner::StepTimings step = learner.learn({});
  EXPECT_GT(step.update, 0) << "the learner did not finetune";
  return learner.predict(descriptor->describe(images));
}

// The views in a bundle's views files, and in the one of the views a save added (read after the first, which
// holds the generator).
ile::io::BundleViews views_in(const fs::path& bundle) {
  const nlohmann::json manifest = manifest_of(bundle);
  std::vector<fs::path> files;
  for (const std::string& role : ile::io::views_roles(manifest))
    files.push_back(bundle / manifest["files"][role]["name"].get<std::string>());
  return ile::io::read_bundle_views(files);
}
std::size_t views_added_in(const fs::path& bundle, const std::string& role) {
  const nlohmann::json files = manifest_of(bundle)["files"];
  const fs::path first = bundle / files["views"]["name"].get<std::string>();
  return ile::io::read_bundle_views({first, bundle / files[role]["name"].get<std::string>()}).views.size() -
         ile::io::read_bundle_views({first}).views.size();
}

TEST_F(Retrain, TheRetrainedRecognizerPredictsLikeTheLearnerAfterTheSameFinetune) {
  at::set_num_threads(1);  // the Recognizer's one thread: no rounding apart
  const fs::path folder = bundle("same");
  const nlohmann::json exported = manifest_of(folder);
  EXPECT_TRUE(fs::exists(folder / "views.h5"));
  EXPECT_EQ(exported["finetune"]["epochs_run"], 4);  // 2 batches x (1 + 1) epochs
  EXPECT_EQ(exported["finetune"]["head_epochs"], 1);
  EXPECT_EQ(exported["model_version"], 0);

  const std::vector<cv::Mat> images = ile::testing::small_fashion_mnist_test_images();
  ile::train::FinetuneConfig config;
  const std::vector<ile::memory::Prediction> expected = learner_after_finetune(checkpoint(), images, config);

  ile::Recognizer recognizer = ile::Recognizer::open(folder, {1});
  ASSERT_TRUE(recognizer.has_views());
  const std::vector<ile::Recognition> before = recognizer.classify(images);
  std::vector<ile::RetrainProgress> heard;
  const ile::RetrainOutcome outcome = recognizer.retrain({}, [&](const ile::RetrainProgress& p) {
    heard.push_back(p);
    return true;
  }).get();
  EXPECT_TRUE(outcome.completed);
  EXPECT_EQ(outcome.model_version, 1u);
  EXPECT_EQ(recognizer.model_version(), 1u);
  EXPECT_EQ(outcome.views, recognizer.clusters());

  const std::vector<ile::Recognition> got = recognizer.classify(images);
  ASSERT_EQ(got.size(), expected.size());
  std::size_t moved = 0;
  for (std::size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].label_id, expected[i].label) << "image " << i;
    EXPECT_NEAR(got[i].distance, expected[i].distance, 1e-4) << "image " << i;
    EXPECT_FLOAT_EQ(got[i].confidence, expected[i].confidence) << "image " << i;
    EXPECT_EQ(got[i].model_version, 1u);
    if (std::abs(got[i].distance - before[i].distance) > 1e-3) ++moved;
  }
  EXPECT_GT(moved, got.size() / 2) << "the retrain left the embedding as it was: the comparison proves little";

  // Progress: every phase in order, monotone, ending at 1.
  ASSERT_FALSE(heard.empty());
  std::vector<std::string> phases;
  for (std::size_t i = 0; i < heard.size(); ++i) {
    if (phases.empty() || phases.back() != heard[i].phase) phases.push_back(heard[i].phase);
    if (i > 0) EXPECT_GE(heard[i].progress, heard[i - 1].progress - 1e-6) << i;
    EXPECT_GE(heard[i].eta_seconds, 0);
  }
  EXPECT_EQ(phases, (std::vector<std::string>{"features", "head", "all layers", "re-embedding"}));
  EXPECT_NEAR(heard.back().progress, 1.0, 1e-6);

  // save() persists the new encoder, views and version; the reopened bundle predicts the same.
  recognizer.save();
  const nlohmann::json saved = manifest_of(folder);
  EXPECT_EQ(saved["model_version"], 1);
  EXPECT_EQ(saved["finetune"]["epochs_run"], 4 + config.head_epochs + config.all_epochs);
  EXPECT_EQ(saved["files"]["encoder"]["name"], "encoder-1.h5");
  EXPECT_EQ(saved["files"]["views"]["name"], "views-1.h5");
  EXPECT_FALSE(fs::exists(folder / "encoder.h5"));
  EXPECT_FALSE(fs::exists(folder / "views.h5"));
  ile::Recognizer reopened = ile::Recognizer::open(folder, {1});
  EXPECT_EQ(reopened.model_version(), 1u);
  const std::vector<ile::Recognition> again = reopened.classify(images);
  for (std::size_t i = 0; i < again.size(); ++i) {
    EXPECT_EQ(again[i].label_id, got[i].label_id) << "image " << i;
    EXPECT_NEAR(again[i].distance, got[i].distance, 1e-5) << "image " << i;
  }
}

// While it trains, classify answers with the old model and teach is kept: the taught view is re-embedded with
// the new encoder at the swap (its own embedding then is its centroid: distance about 0 to itself).
TEST_F(Retrain, ClassifyAndTeachGoOnDuringARetrainAndTheTaughtViewsAreReembedded) {
  const fs::path folder = bundle("concurrent");
  ile::Recognizer recognizer = ile::Recognizer::open(folder, {1});
  const std::vector<cv::Mat> images = ile::testing::small_fashion_mnist_test_images();
  std::atomic<bool> training{false}, taught{false};
  const cv::Mat gray(32, 32, CV_8UC1, cv::Scalar(90));
  // The retrain runs in a thread of its own; its reporter runs there, outside the Recognizer's lock: a teach
  // there comes while the new encoder trains.
  std::future<ile::RetrainOutcome> retraining = recognizer.retrain({1, 3, 1}, [&](const ile::RetrainProgress& p) {
    if (p.phase == "all layers" && !taught) {
      recognizer.teach(std::vector<cv::Mat>(5, gray), "gray");
      taught = true;
    }
    if (p.phase == "all layers") training = true;
    return true;
  });
  EXPECT_THROW(recognizer.retrain(), std::logic_error);  // one at a time
  const auto finished = [&] { return retraining.wait_for(std::chrono::seconds(0)) == std::future_status::ready; };
  while (!training && !finished()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  std::size_t during = 0;
  while (!finished())  // answered by the old model, so while the new one trained
    if (recognizer.classify(images[during % images.size()]).model_version == 0) ++during;
  const ile::RetrainOutcome outcome = retraining.get();
  EXPECT_TRUE(outcome.completed);
  EXPECT_GT(during, 0u) << "no classification answered during the retrain";
  ASSERT_TRUE(taught);
  const ile::Recognition r = recognizer.classify(gray);
  EXPECT_EQ(r.label, "gray");
  EXPECT_EQ(r.model_version, 1u);
  // Re-embedded: about 0 (batches of other sizes round apart); left with the old encoder's embedding it would be
  // as far as the retrain moved the embeddings (0.05 and more here, as the first test's images show).
  EXPECT_LT(r.distance, 5e-3);
  recognizer.save();
  ile::Recognizer reopened = ile::Recognizer::open(folder, {1});
  EXPECT_EQ(reopened.classify(gray).label, "gray");
  EXPECT_EQ(reopened.model_version(), 1u);
  EXPECT_EQ(recognizer.retrain({0, 1, 1}).get().model_version, 2u);  // the next may start once one has ended
}

// Its draws come from a generator of its own: LibTorch's default generator seeded and drawn from all along in
// another thread (as Recognizer::open or a learner would) leaves the retrained network as it was. With flips on
// (augment), which draw, and a label taught first, whose new head row is drawn.
TEST_F(Retrain, ARetrainDrawsFromAGeneratorOfItsOwn) {
  at::set_num_threads(1);
  const std::vector<cv::Mat> images = ile::testing::small_fashion_mnist_test_images();
  const cv::Mat gray(32, 32, CV_8UC1, cv::Scalar(90));
  const auto retrained = [&](const std::string& name, bool augment, bool draw_meanwhile) {
    const fs::path folder = bundle(name);
    nlohmann::json manifest = manifest_of(folder);
    manifest["finetune"]["augment"] = augment;
    std::ofstream(folder / "manifest.json") << manifest.dump(2) << "\n";
    ile::Recognizer recognizer = ile::Recognizer::open(folder, {1});
    recognizer.teach(std::vector<cv::Mat>(2, gray), "gray");
    std::future<ile::RetrainOutcome> retraining = recognizer.retrain();
    std::uint64_t draws = 0;
    while (retraining.wait_for(std::chrono::milliseconds(draw_meanwhile ? 0 : 5)) != std::future_status::ready)
      if (draw_meanwhile) {
        torch::manual_seed(draws++);
        torch::rand({256});
      }
    EXPECT_TRUE(retraining.get().completed);
    if (draw_meanwhile) EXPECT_GT(draws, 0u);
    std::vector<float> distances;
    for (const ile::Recognition& r : recognizer.classify(images)) distances.push_back(r.distance);
    return distances;
  };
  const std::vector<float> alone = retrained("generator-alone", true, false);
  EXPECT_EQ(retrained("generator-beside-draws", true, true), alone);
  EXPECT_NE(retrained("generator-no-flips", false, false), alone) << "the flips changed nothing: the test proves little";
}

// A taught camera frame is kept at the encoder's input size (32 px here), a smaller view as it came; the encoder
// makes the same input of the frame and of what is kept.
TEST_F(Retrain, TaughtFramesAreKeptAtTheEncodersInputSize) {
  at::set_num_threads(1);
  const fs::path folder = bundle("frames");
  ile::Recognizer recognizer = ile::Recognizer::open(folder, {1});
  cv::Mat frame(480, 640, CV_8UC3), small(20, 24, CV_8UC3);
  cv::randu(frame, 0, 255);
  cv::randu(small, 0, 255);
  recognizer.teach(frame, "frame");
  recognizer.teach(small, "small");
  recognizer.save();
  const ile::io::BundleViews saved = views_in(folder);
  const std::vector<std::string> labels = recognizer.labels();
  const auto kept = [&](const std::string& label) {
    const int id = static_cast<int>(std::find(labels.begin(), labels.end(), label) - labels.begin());
    for (const auto& [view_id, view] : saved.views)
      if (view.label == id) return view.image;
    ADD_FAILURE() << "no view of " << label << " in the bundle";
    return cv::Mat();
  };
  const cv::Mat kept_frame = kept("frame"), kept_small = kept("small");
  EXPECT_EQ(kept_frame.size(), cv::Size(32, 32));
  EXPECT_EQ(kept_frame.channels(), 3);
  EXPECT_EQ(kept_small.size(), small.size());
  EXPECT_EQ(cv::norm(kept_small, small, cv::NORM_INF), 0);
  const ile::Recognition of_frame = recognizer.classify(frame), of_kept = recognizer.classify(kept_frame);
  EXPECT_EQ(of_frame.label, "frame");
  EXPECT_EQ(of_kept.label, "frame");
  EXPECT_FLOAT_EQ(of_kept.distance, of_frame.distance);
}

// A teach's save writes the views taught since the last save, in a file of their own, not all views again; once
// the views no cluster refers to any more outweigh the rest, a save writes the live ones alone and removes the
// other files. Each reopened bundle has the views of its clusters. (With cap 2 and the random policy, a teach
// drops one of the label's 3 views at random: views on disk die often.)
TEST_F(Retrain, ASaveWritesTheNewViewsAndAllOnceMostAreGone) {
  const fs::path folder = bundle("incremental");
  nlohmann::json manifest = manifest_of(folder);
  manifest["memory"]["policy"] = "random";
  std::ofstream(folder / "manifest.json") << manifest.dump(2) << "\n";
  ile::Recognizer recognizer = ile::Recognizer::open(folder, {1});
  const std::size_t exported = views_in(folder).views.size();
  ASSERT_EQ(exported, recognizer.clusters());
  bool rewrote = false;
  std::size_t most_files = 1;
  for (int taught = 1; taught <= 60 && !rewrote; ++taught) {
    recognizer.teach(cv::Mat(32, 32, CV_8UC1, cv::Scalar(4 * taught)), "shade");
    recognizer.save();
    manifest = manifest_of(folder);
    const std::vector<std::string> roles = ile::io::views_roles(manifest);
    const std::string added = "views-" + std::to_string(manifest["generation"].get<int>());
    rewrote = manifest["files"]["views"]["name"] != "views.h5";
    if (rewrote) {  // every views file replaced by one of the live views
      EXPECT_EQ(roles, std::vector<std::string>{"views"});
      EXPECT_EQ(views_in(folder).views.size(), recognizer.clusters());
      EXPECT_GT(taught, 2);
    } else if (roles.size() > most_files) {  // the taught view stays: a file of that view alone
      ASSERT_EQ(roles.size(), most_files + 1);
      EXPECT_EQ(roles.back(), added);
      EXPECT_EQ(views_added_in(folder, added), 1u) << "save " << taught;
      most_files = roles.size();
    } else {  // the taught view was dropped at once: no views file
      EXPECT_EQ(roles.size(), most_files);
    }
    ile::Recognizer reopened = ile::Recognizer::open(folder, {1});
    EXPECT_EQ(reopened.clusters(), recognizer.clusters());
    const cv::Mat probe(32, 32, CV_8UC1, cv::Scalar(2 * taught));
    const ile::Recognition expected = recognizer.classify(probe), got = reopened.classify(probe);
    EXPECT_EQ(got.label, expected.label);
    EXPECT_FLOAT_EQ(got.distance, expected.distance);
  }
  EXPECT_TRUE(rewrote) << "60 saves and the dead views never outweighed the live";
  EXPECT_GT(most_files, 2u);
  std::size_t files = 0;
  for (const auto& entry : fs::directory_iterator(folder))
    if (entry.path().filename().string().rfind("views", 0) == 0) ++files;
  EXPECT_EQ(files, 1u);
  EXPECT_TRUE(recognizer.retrain({1, 0, 1}).get().completed);  // retrains on what it keeps
}

TEST_F(Retrain, ACancelledRetrainKeepsTheModel) {
  const fs::path folder = bundle("cancelled");
  ile::Recognizer recognizer = ile::Recognizer::open(folder, {1});
  const std::vector<cv::Mat> images = ile::testing::small_fashion_mnist_test_images();
  const std::vector<ile::Recognition> before = recognizer.classify(images);
  int calls = 0;
  const ile::RetrainOutcome outcome = recognizer.retrain({}, [&](const ile::RetrainProgress& p) {
    return ++calls < 3 || p.phase == "features";
  }).get();
  EXPECT_FALSE(outcome.completed);
  EXPECT_EQ(outcome.model_version, 0u);
  EXPECT_EQ(recognizer.model_version(), 0u);
  const std::vector<ile::Recognition> after = recognizer.classify(images);
  for (std::size_t i = 0; i < after.size(); ++i) EXPECT_FLOAT_EQ(after[i].distance, before[i].distance) << i;
  // Another retrain may follow a cancelled one.
  EXPECT_TRUE(recognizer.retrain({0, 1, 1}).get().completed);
  EXPECT_EQ(recognizer.model_version(), 1u);
  // A Recognizer destroyed during a retrain stops it and waits: nothing runs on after it.
  std::atomic<bool> heard{false};
  {
    ile::Recognizer going = ile::Recognizer::open(folder, {1});
    auto retraining = going.retrain({0, 1000, 1}, [&](const ile::RetrainProgress&) { return heard = true; });
    while (!heard) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
}

// A save that fails part-way (here its views file cannot be written) leaves the bundle as it was; the next save
// starts over and keeps everything.
TEST_F(Retrain, AFailedSaveLeavesTheBundleAsItWasAndTheNextSaveWorks) {
  const fs::path folder = bundle("failed-save");
  ile::Recognizer recognizer = ile::Recognizer::open(folder, {1});
  const cv::Mat gray(32, 32, CV_8UC1, cv::Scalar(90));
  recognizer.teach(std::vector<cv::Mat>(5, gray), "gray");
  fs::create_directories(folder / "views-1.h5" / "in-the-way");
  EXPECT_THROW(recognizer.save(), std::exception);
  EXPECT_EQ(ile::Recognizer::open(folder, {1}).labels().size(), 10u);  // as it was
  fs::remove_all(folder / "views-1.h5");
  recognizer.save();
  ile::Recognizer reopened = ile::Recognizer::open(folder, {1});
  EXPECT_EQ(reopened.labels().size(), 11u);
  EXPECT_EQ(reopened.classify(gray).label, "gray");
  EXPECT_TRUE(reopened.retrain({0, 1, 1}).get().completed);  // the views saved are those of the memory
}

TEST_F(Retrain, BundlesWithoutViewsAndBadInputAreRefused) {
  // An exported bundle without --with-views has nothing to retrain on.
  const fs::path plain = dir_->path() / "plain";
  const auto exported = run_ile("export --checkpoint " + checkpoint().string() + " --out " + plain.string());
  ASSERT_EQ(exported.status, 0) << exported.output;
  ile::Recognizer recognizer = ile::Recognizer::open(plain, {1});
  EXPECT_FALSE(recognizer.has_views());
  try {
    recognizer.retrain();
    ADD_FAILURE() << "retrained without views";
  } catch (const std::logic_error& e) {
    EXPECT_NE(std::string(e.what()).find("--with-views"), std::string::npos) << e.what();
  }
  // A retrain refused for its options leaves none running.
  ile::Recognizer with_views = ile::Recognizer::open(bundle("refused"), {1});
  EXPECT_THROW(with_views.retrain({std::nullopt, std::nullopt, 0}), std::invalid_argument);
  EXPECT_THROW(with_views.retrain({-1, std::nullopt, 1}), std::invalid_argument);
  EXPECT_TRUE(with_views.retrain({0, 1, 1}).get().completed);

  const auto cli = run_ile("retrain --bundle " + plain.string());
  EXPECT_NE(cli.status, 0);
  EXPECT_NE(cli.output.find("holds no views"), std::string::npos) << cli.output;

  // A static descriptor has no encoder to retrain.
  const fs::path raw_run = dir_->path() / "raw-run";
  const auto raw = run_ile("run --data.train_per_class 4 --data.test_per_class 2 --data.classes_per_batch 5 --descriptor.kind raw"
                           " --descriptor.size 8"
                           " --learner.variant inc --output.dir " + raw_run.string());
  ASSERT_EQ(raw.status, 0) << raw.output;
  const auto refused = run_ile("export --with-views --checkpoint " + (raw_run / "checkpoints" / "step-000002.h5").string() +
                               " --out " + (dir_->path() / "raw-bundle").string());
  EXPECT_NE(refused.status, 0);
  EXPECT_NE(refused.output.find("descriptor raw has none"), std::string::npos) << refused.output;
  EXPECT_FALSE(fs::exists(dir_->path() / "raw-bundle"));

  // A manifest whose finetune section is missing or out of range names the key.
  const fs::path folder = bundle("bad-manifest");
  const nlohmann::json manifest = manifest_of(folder);
  const auto expect_refused = [&](const std::function<void(nlohmann::json&)>& change, const std::string& fragment) {
    nlohmann::json changed = manifest;
    change(changed);
    std::ofstream(folder / "manifest.json") << changed.dump();
    try {
      ile::Recognizer::open(folder, {1});
      ADD_FAILURE() << "opened; expected an error with " << fragment;
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  expect_refused([](nlohmann::json& m) { m.erase("finetune"); }, "finetune (a bundle with views retrains with it) is missing");
  expect_refused([](nlohmann::json& m) { m["finetune"]["batch_size"] = 2; }, "finetune.batch_size must be an integer in [4,");
  expect_refused([](nlohmann::json& m) { m["finetune"]["all_lr"] = -1; }, "finetune.all_lr");
  expect_refused([](nlohmann::json& m) { m["finetune"]["augment"] = 1; }, "finetune.augment must be true or false");
  expect_refused([](nlohmann::json& m) { m["files"]["views"]["bytes"] = 3; }, "views.h5: ");
  expect_refused([](nlohmann::json& m) { m["finetune"]["momentum"] = 1; }, "finetune.momentum must be < 1");
  expect_refused([](nlohmann::json& m) { m["finetune"]["head_lr"] = 0; }, "finetune.head_lr must be > 0");
}

TEST_F(Retrain, TheRetrainCommandSavesTheNextModelVersion) {
  const fs::path folder = bundle("command");
  const auto retrained = run_ile("retrain --bundle " + folder.string() + " --head-epochs 1 --all-epochs 1");
  ASSERT_EQ(retrained.status, 0) << retrained.output;
  EXPECT_NE(retrained.output.find("model version 1; saved"), std::string::npos) << retrained.output;
  EXPECT_EQ(manifest_of(folder)["model_version"], 1);
  EXPECT_EQ(ile::Recognizer::open(folder, {1}).model_version(), 1u);
  const auto bad = run_ile("retrain --bundle " + folder.string() + " --all-epochs -1");
  EXPECT_NE(bad.status, 0);
  EXPECT_NE(bad.output.find("--all-epochs"), std::string::npos) << bad.output;
}

}  // namespace
