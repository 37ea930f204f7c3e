// End to end: a run's checkpoint exported as a bundle predicts what the learner predicts at that checkpoint;
// teaching a new label makes the bundle recognise it; bad bundles fail clearly; ile classify/teach/bench classify.
#include "cli/ile_command.h"
#include "support.h"
#include "ile/data/fashion_mnist.h"
#include "ile/io/bundle.h"
#include "ile/io/checkpoint.h"
#include "ile/io/recognizer.h"
#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <fstream>
#include <iterator>
#include <functional>
#include <set>
#include <thread>

namespace {

namespace fs = std::filesystem;
using ile::testing::read_text;
using ile::testing::run_ile;
using ile::TempDir;

const std::string kData = " --data.train_per_class 20 --data.test_per_class 10 --data.classes_per_batch 5";

// The learner of `checkpoint`, rebuilt from its config and restored, predicting `images`.
std::vector<ile::memory::Prediction> learner_predictions(const fs::path& checkpoint, const std::vector<cv::Mat>& images) {
  const ile::io::Checkpoint c = ile::io::read_checkpoint(checkpoint);
  const auto descriptor = ile::descriptors::make_descriptor(ile::io::descriptor_config_from(c.config));
  ile::learner::Learner learner(*descriptor, ile::io::memory_config_from(c.config, c.variant));
  ile::io::restore_checkpoint(c, learner, nullptr);
  return learner.predict(descriptor->describe(images));
}

// `diverse`: the embedding must tell the test images apart, so that equal predictions mean something. (A tiny
// finetuned MobileNetV2 at 32 px collapses its embedding, so that check is for unfinetuned runs.)
void expect_same_predictions(const fs::path& checkpoint, const fs::path& bundle, bool diverse) {
  const std::vector<cv::Mat> images = ile::testing::small_fashion_mnist_test_images();
  const std::vector<ile::memory::Prediction> expected = learner_predictions(checkpoint, images);
  ile::Recognizer recognizer = ile::Recognizer::open(bundle, {1});  // the learner's one thread: no rounding apart
  const std::vector<ile::Recognition> got = recognizer.classify(images);
  ASSERT_EQ(got.size(), expected.size());
  std::set<float> distances;
  for (std::size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].label_id, expected[i].label) << "image " << i;
    EXPECT_NEAR(got[i].distance, expected[i].distance, 1e-4) << "image " << i;
    EXPECT_FLOAT_EQ(got[i].confidence, expected[i].confidence) << "image " << i;
    distances.insert(expected[i].distance);
  }
  if (diverse) EXPECT_GT(distances.size(), images.size() / 2) << "degenerate embedding: the comparison proves little";
}

class Bundle : public ::testing::Test {
 protected:
  fs::path run(const std::string& options) {
    const fs::path out = dir_.path() / "run";
    const auto command = run_ile("run" + kData + options + " --output.dir " + out.string());
    EXPECT_EQ(command.status, 0) << command.output;
    return out / "checkpoints" / "step-000002.h5";
  }
  fs::path export_bundle(const fs::path& checkpoint) {
    const fs::path bundle = dir_.path() / "bundle";
    const auto command = run_ile("export --checkpoint " + checkpoint.string() + " --out " + bundle.string());
    EXPECT_EQ(command.status, 0) << command.output;
    return bundle;
  }
  TempDir dir_{"ile-test-bundle"};
};

TEST_F(Bundle, ACnnBundlePredictsLikeTheLearner) {
  const fs::path checkpoint = run(
      " --descriptor.kind mobilenet_v2 --encoder.input_size 32 --learner.variant inc+d --memory.cap 8"
      " --memory.metric cosine");
  const fs::path bundle = export_bundle(checkpoint);
  EXPECT_TRUE(fs::exists(bundle / "encoder.h5"));
  expect_same_predictions(checkpoint, bundle, true);

  std::ifstream manifest(bundle / "manifest.json");
  const nlohmann::json m = nlohmann::json::parse(manifest);
  EXPECT_EQ(m["memory"]["cap"], 8);
  EXPECT_EQ(m["memory"]["metric"], "cosine");
  EXPECT_EQ(m["descriptor"]["encoder"]["input_size"], 32);
}

// A robot pipeline built in C++ has no Python: export, classify and teach must not need one.
TEST_F(Bundle, ExportClassifyAndTeachRunWithoutPython) {
  const fs::path checkpoint = run(" --descriptor.kind mobilenet_v2 --encoder.input_size 32 --learner.variant inc");
  const std::string no_python = "PATH=/nonexistent ILE_PYTHON=/nonexistent/python3";
  const fs::path bundle = dir_.path() / "bundle";
  const auto exported = run_ile("export --checkpoint " + checkpoint.string() + " --out " + bundle.string(), no_python);
  ASSERT_EQ(exported.status, 0) << exported.output;
  cv::Mat view(32, 32, CV_8UC1, cv::Scalar(90));
  const fs::path image = dir_.path() / "view.png";
  cv::imwrite(image.string(), view);
  std::string five;  // k = 5: five views of it outvote the garments
  for (int i = 0; i < 5; ++i) five += " " + image.string();
  const auto taught = run_ile("teach --bundle " + bundle.string() + " --label gray" + five, no_python);
  ASSERT_EQ(taught.status, 0) << taught.output;
  const auto classified = run_ile("classify --bundle " + bundle.string() + " " + image.string(), no_python);
  ASSERT_EQ(classified.status, 0) << classified.output;
  EXPECT_NE(classified.output.find(image.string() + ",gray,1.000,"), std::string::npos) << classified.output;
}

TEST_F(Bundle, ACnnBundleCarriesTheFinetunedWeightsAndGrownHead) {
  const fs::path checkpoint = run(
      " --descriptor.kind mobilenet_v2 --encoder.input_size 32 --learner.variant inc+d+r --memory.cap 4"
      " --train.head_epochs 1 --train.all_epochs 1");
  expect_same_predictions(checkpoint, export_bundle(checkpoint), false);
}

TEST_F(Bundle, AStaticDescriptorBundleHasNoEncoderAndLearnsNewLabels) {
  const fs::path checkpoint = run(" --descriptor.kind raw --descriptor.size 16 --learner.variant inc+d --memory.cap 5");
  const fs::path bundle = export_bundle(checkpoint);
  EXPECT_FALSE(fs::exists(bundle / "encoder.h5"));
  expect_same_predictions(checkpoint, bundle, true);

  // A pattern unlike any garment, taught under a new label, is then recognised; the taught bundle persists.
  cv::Mat checker(28, 28, CV_8UC1);
  for (int y = 0; y < 28; ++y)
    for (int x = 0; x < 28; ++x) checker.at<uchar>(y, x) = ((x / 4 + y / 4) % 2) ? 255 : 0;
  const fs::path image = dir_.path() / "checker.png";
  cv::imwrite(image.string(), checker);
  std::string five;
  for (int i = 0; i < 5; ++i) five += " " + image.string();
  // What interrupted saves left (an encoder's file is as large as the network) goes with the next save; a file of
  // the user's stays.
  std::ofstream(bundle / "encoder-9.h5") << "leftover";
  std::ofstream(bundle / "memory-3.h5.tmp.99") << "leftover";
  std::ofstream(bundle / "labels-3000000000.json") << "leftover";  // beyond a generation's bound: passed over
  std::ofstream(bundle / "notes.txt") << "precious";
  const auto taught = run_ile("teach --bundle " + bundle.string() + " --label checkerboard" + five);
  ASSERT_EQ(taught.status, 0) << taught.output;
  EXPECT_FALSE(fs::exists(bundle / "encoder-9.h5"));
  EXPECT_FALSE(fs::exists(bundle / "memory-3.h5.tmp.99"));
  EXPECT_FALSE(fs::exists(bundle / "labels-3000000000.json"));
  EXPECT_EQ(read_text(bundle / "notes.txt"), "precious");
  fs::remove(bundle / "notes.txt");
  const auto classified = run_ile("classify --bundle " + bundle.string() + " " + image.string());
  ASSERT_EQ(classified.status, 0) << classified.output;
  EXPECT_NE(classified.output.find("path,label,confidence,distance\r\n" + image.string() + ",checkerboard,1.000,"),
            std::string::npos)
      << classified.output;
  // teach wrote the memory under a new name with the manifest's hashes, and removed the exported one. Its
  // generation is above every one in the folder (the leftover encoder-9.h5's): a save never writes over a file
  // that a manifest may name.
  EXPECT_FALSE(fs::exists(bundle / "memory.h5"));
  EXPECT_TRUE(fs::exists(bundle / "memory-10.h5"));
  EXPECT_EQ(ile::testing::read_json(bundle / "manifest.json")["generation"], 10);
  ile::Recognizer reopened = ile::Recognizer::open(bundle);
  EXPECT_EQ(reopened.labels().back(), "checkerboard");
  EXPECT_EQ(reopened.classify(checker).label, "checkerboard");
  // A colour view of it is described as the gray views this memory learned (raw's width follows the channels).
  cv::Mat colour;
  cv::cvtColor(checker, colour, cv::COLOR_GRAY2BGR);
  const ile::Recognition coloured = reopened.classify(colour);
  EXPECT_EQ(coloured.label, "checkerboard");
  EXPECT_FLOAT_EQ(coloured.distance, reopened.classify(checker).distance);
  ASSERT_FALSE(coloured.top_labels.empty());
  EXPECT_EQ(coloured.top_labels.front(), "checkerboard");
  EXPECT_EQ(coloured.top_scores.front(), coloured.confidence);

  const fs::path figures_file = dir_.path() / "classify.json";
  const auto bench = run_ile("bench classify --bundle " + bundle.string() + " --repeats 20 " + image.string() +
                             " --loads busy-thread --out " + figures_file.string());
  ASSERT_EQ(bench.status, 0) << bench.output;
  EXPECT_NE(bench.output.find("| load | threads at end | p50 ms | p99 ms | images/s | p99 / p99 alone |"),
            std::string::npos)
      << bench.output;
  EXPECT_NE(bench.output.find("threads auto"), std::string::npos) << bench.output;  // the default
  const nlohmann::json figures = ile::testing::read_json(figures_file);
  EXPECT_EQ(figures["calls"], 20);
  for (const char* load : {"alone", "busy-thread"}) {
    const nlohmann::json& l = figures["loads"][load];
    EXPECT_LE(l["p50_ms"].get<double>(), l["p99_ms"].get<double>()) << load;
    EXPECT_GE(l["threads_at_end"].get<int>(), 1) << load;
  }
  EXPECT_EQ(figures["loads"]["alone"]["p99_ratio_to_alone"], 1.0);
}

// Commands that only infer follow the load by default (a robot's CPU is shared), and say so; a training run keeps
// a fixed count, since its numbers must not depend on the load.
TEST_F(Bundle, InferenceCommandsFollowTheLoadByDefaultAndTrainingKeepsItsThreads) {
  const fs::path out = dir_.path() / "run";
  const auto trained = run_ile("run" + kData + " --descriptor.kind raw --descriptor.size 16 --output.dir " + out.string());
  ASSERT_EQ(trained.status, 0) << trained.output;
  EXPECT_NE(trained.output.find("1 thread(s), output in"), std::string::npos) << trained.output;  // OMP_NUM_THREADS
  EXPECT_EQ(trained.output.find("(auto: following the load"), std::string::npos) << trained.output;
  const fs::path bundle = export_bundle(out / "checkpoints" / "step-000002.h5");
  const fs::path image = dir_.path() / "gray.png";
  cv::imwrite(image.string(), cv::Mat(28, 28, CV_8UC1, cv::Scalar(90)));
  for (const std::string& command :
       {"classify --bundle " + bundle.string() + " " + image.string(),
        "teach --bundle " + bundle.string() + " --label gray " + image.string(),
        "embed --size 32 --out " + (dir_.path() / "embedded.csv").string() + " " + image.string()}) {
    const auto inferred = run_ile(command);
    ASSERT_EQ(inferred.status, 0) << command << "\n" << inferred.output;
    EXPECT_NE(inferred.output.find("thread(s) (auto: following the load"), std::string::npos)
        << command << "\n" << inferred.output;
    // A bundle's classify of a 16-value descriptor is no faster on two threads: auto stays at one.
    if (command.rfind("embed", 0) != 0 && std::thread::hardware_concurrency() > 1)
      EXPECT_NE(inferred.output.find("1 thread(s) (auto: following the load, at most 1)"), std::string::npos)
          << command << "\n" << inferred.output;
  }
  const auto fixed = run_ile("classify --threads 1 --bundle " + bundle.string() + " " + image.string());
  ASSERT_EQ(fixed.status, 0) << fixed.output;
  EXPECT_NE(fixed.output.find("1 thread(s)\n"), std::string::npos) << fixed.output;
  const auto help = run_ile("classify --help");
  EXPECT_NE(help.output.find("auto by default here"), std::string::npos) << help.output;
}

// Labels that would break classify's output, or are not names at all, are refused; any other label comes out of
// classify's CSV as it went in.
TEST_F(Bundle, TeachRefusesBadLabelsAndClassifyQuotesTheRest) {
  const fs::path bundle = export_bundle(run(" --descriptor.kind raw --descriptor.size 16 --learner.variant inc"));
  const fs::path image = dir_.path() / "gray.png";
  cv::imwrite(image.string(), cv::Mat(28, 28, CV_8UC1, cv::Scalar(90)));
  // ... and the reserved "unknown", labels only of invisible characters (NBSP, a zero-width space), a label of
  // more than 256 characters (issue 30).
  for (const std::string& label : {std::string("''"), std::string("'   '"), std::string("\"$(printf 'two\\nlines')\""),
                                   std::string("' padded'"), std::string("unknown"),
                                   std::string("\"$(printf '\\302\\240')\""),
                                   std::string("\"$(printf '\\342\\200\\213\\342\\200\\213')\""),
                                   std::string(257, 'a')}) {
    const auto taught = run_ile("teach --bundle " + bundle.string() + " --label " + label + " " + image.string());
    EXPECT_NE(taught.status, 0) << label;
    EXPECT_NE(taught.output.find("label"), std::string::npos) << taught.output;
  }
  std::string five;  // enough views to take all k = 5 votes
  for (int i = 0; i < 5; ++i) five += " " + image.string();
  const auto taught = run_ile("teach --bundle " + bundle.string() + " --label '\"mug\", blue'" + five);
  ASSERT_EQ(taught.status, 0) << taught.output;
  // An emoji ends in a variation selector, which is invisible but not white space.
  const fs::path dark = dir_.path() / "dark.png";
  cv::imwrite(dark.string(), cv::Mat(28, 28, CV_8UC1, cv::Scalar(250)));
  const auto heart = run_ile("teach --bundle " + bundle.string() +
                             " --label \"$(printf 'mug \\342\\235\\244\\357\\270\\217')\" " + dark.string());
  EXPECT_EQ(heart.status, 0) << heart.output;
  const auto classified =
      run_ile("classify --bundle " + bundle.string() + " " + image.string() + " " + (dir_.path() / "none.png").string());
  EXPECT_EQ(classified.status, 1) << "a bad image fails the command, after the others are classified";
  EXPECT_NE(classified.output.find(image.string() + ",\"\"\"mug\"\", blue\",1.000,"), std::string::npos)
      << classified.output;
  EXPECT_NE(classified.output.find("none.png"), std::string::npos) << classified.output;

  // stdout is the CSV alone: the error line goes to stderr.
  const fs::path errors = dir_.path() / "stderr.txt";
  const auto split = run_ile("classify --bundle " + bundle.string() + " " + image.string() + " " +
                                 (dir_.path() / "none.png").string(),
                             "", errors.string());
  EXPECT_EQ(split.status, 1);
  EXPECT_EQ(split.output,
            "path,label,confidence,distance\r\n" + image.string() + ",\"\"\"mug\"\", blue\",1.000,0.000000\r\n");
  std::ifstream error_text(errors);
  const std::string stderr_text{std::istreambuf_iterator<char>(error_text), {}};
  EXPECT_NE(stderr_text.find((dir_.path() / "none.png").string() + " not found"), std::string::npos) << stderr_text;

  // A label must be UTF-8 (results and bundles are JSON); a colour image is described as the gray views this
  // memory learned.
  const auto latin1 =
      run_ile("teach --bundle " + bundle.string() + " --label \"$(printf 'mug\\377')\" " + image.string());
  EXPECT_NE(latin1.status, 0);
  EXPECT_NE(latin1.output.find("not valid UTF-8"), std::string::npos) << latin1.output;
  const cv::Mat colour_image(28, 28, CV_8UC3, cv::Scalar(10, 90, 200));
  cv::Mat gray_image;
  cv::cvtColor(colour_image, gray_image, cv::COLOR_BGR2GRAY);
  const fs::path colour = dir_.path() / "colour.png", gray = dir_.path() / "gray-of-colour.png";
  cv::imwrite(colour.string(), colour_image);
  cv::imwrite(gray.string(), gray_image);
  const auto mixed = run_ile("classify --bundle " + bundle.string() + " " + colour.string() + " " + gray.string(),
                             "", "/dev/null");
  EXPECT_EQ(mixed.status, 0) << mixed.output;
  const auto row_after = [&](const fs::path& file) {
    const std::size_t at = mixed.output.find(file.string() + ",");
    return at == std::string::npos ? std::string("(none)")
                                   : mixed.output.substr(at + file.string().size(),
                                                         mixed.output.find('\n', at) - at - file.string().size());
  };
  EXPECT_EQ(row_after(colour), row_after(gray)) << mixed.output;
}

// Every file's size and SHA-256 are in the manifest: a damaged file is refused, naming it; so are manifests
// whose entries point outside the bundle or whose values no reader could use.
TEST_F(Bundle, DamagedFilesAndInvalidManifestsAreRefused) {
  const fs::path bundle = export_bundle(run(" --descriptor.kind mobilenet_v2 --encoder.input_size 32 --learner.variant inc"));
  const auto expect_open_error = [&](const std::string& fragment) {
    try {
      ile::Recognizer::open(bundle);
      ADD_FAILURE() << "opened; expected an error with " << fragment;
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  const auto flip_bytes = [](const fs::path& file, std::size_t at, int count) {
    std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
    for (int i = 0; i < count; ++i) {
      f.seekg(static_cast<std::streamoff>(at + i));
      const char c = static_cast<char>(f.get() ^ 0x5a);
      f.seekp(static_cast<std::streamoff>(at + i));
      f.put(c);
    }
  };
  const fs::path pristine = dir_.path() / "pristine";
  fs::copy(bundle, pristine);
  const auto restore = [&] {
    fs::remove_all(bundle);
    fs::copy(pristine, bundle);
  };
  ile::Recognizer::open(bundle);

  flip_bytes(bundle / "encoder.h5", fs::file_size(bundle / "encoder.h5") / 2, 4);
  expect_open_error("encoder.h5: its SHA-256 differs from the manifest's");
  restore();
  flip_bytes(bundle / "memory.h5", fs::file_size(bundle / "memory.h5") - 64, 1);
  expect_open_error("memory.h5: its SHA-256 differs");
  restore();
  std::ofstream(bundle / "labels.json", std::ios::app) << " ";
  expect_open_error("labels.json: ");
  restore();

  std::ifstream in(bundle / "manifest.json");
  const nlohmann::json manifest = nlohmann::json::parse(in);
  const auto expect_refused = [&](const std::function<void(nlohmann::json&)>& change, const std::string& fragment) {
    nlohmann::json changed = manifest;
    change(changed);
    std::ofstream(bundle / "manifest.json") << changed.dump();
    expect_open_error(fragment);
  };
  expect_refused([](nlohmann::json& m) { m["format"] = 1; }, "not an ILE bundle manifest");  // found by fuzzing
  expect_refused([](nlohmann::json& m) { m["files"]["memory"]["name"] = "../run/memory.h5"; },
                 "files.memory.name must be a plain file name");
  expect_refused([](nlohmann::json& m) { m["files"]["encoder"]["name"] = "/etc/passwd"; }, "files.encoder.name");
  expect_refused([](nlohmann::json& m) { m["files"].erase("encoder"); }, "needs its encoder");
  expect_refused([](nlohmann::json& m) { m["memory"]["k"] = 0; }, "memory.k must be an integer in [1,");
  expect_refused([](nlohmann::json& m) { m["memory"]["k"] = 2.5; }, "memory.k");
  expect_refused([](nlohmann::json& m) { m["memory"]["k"] = "5"; }, "memory.k");
  expect_refused([](nlohmann::json& m) { m["descriptor"]["encoder"]["input_size"] = 8; },
                 "descriptor.encoder.input_size must be an integer in [16, 1024]");
  expect_refused([](nlohmann::json& m) { m["descriptor"]["encoder"]["input_size"] = 4096; }, "input_size");
  expect_refused([](nlohmann::json& m) { m["descriptor"]["encoder"]["arch"] = "resnet50"; },
                 "descriptor.encoder.arch is \"resnet50\", but descriptor.kind is mobilenet_v2");
  expect_refused([](nlohmann::json& m) { m["descriptor"]["encoder"]["mean_rgb"] = {0.5, 0.5, 0.5}; },
                 "descriptor.encoder.mean_rgb is [0.5,0.5,0.5], but the encoder expects");
  expect_refused([](nlohmann::json& m) { m["descriptor"]["encoder"]["std_rgb"] = "1"; }, "descriptor.encoder.std_rgb");
  expect_refused([](nlohmann::json& m) { m["memory"]["unknown_distance"] = -1; }, "memory.unknown_distance");
}

TEST_F(Bundle, ExportReplacesOnlyABundle) {
  const fs::path checkpoint = run(" --descriptor.kind raw --descriptor.size 16 --learner.variant inc");
  const fs::path out = dir_.path() / "photos";
  fs::create_directories(out);
  std::ofstream(out / "holiday.jpg") << "precious";
  const auto refused = run_ile("export --checkpoint " + checkpoint.string() + " --out " + out.string());
  EXPECT_NE(refused.status, 0);
  EXPECT_NE(refused.output.find("is not a bundle folder written by ile"), std::string::npos) << refused.output;
  EXPECT_NE(refused.output.find("--force"), std::string::npos) << refused.output;
  EXPECT_TRUE(fs::exists(out / "holiday.jpg"));
  const fs::path bundle = export_bundle(checkpoint);
  export_bundle(checkpoint);  // a bundle is replaced
  EXPECT_TRUE(ile::io::is_bundle(bundle));

  // A manifest that only claims the format is no bundle, and a bundle's folder keeps what ile did not write.
  const fs::path forged = dir_.path() / "forged";
  fs::create_directories(forged);
  std::ofstream(forged / "manifest.json") << R"({"format":"ile-bundle"})";
  std::ofstream(forged / "thesis.tex") << "precious";
  const auto forged_export = run_ile("export --checkpoint " + checkpoint.string() + " --out " + forged.string());
  EXPECT_NE(forged_export.status, 0);
  EXPECT_NE(forged_export.output.find("is not a bundle folder written by ile"), std::string::npos) << forged_export.output;
  EXPECT_EQ(read_text(forged / "thesis.tex"), "precious");
  std::ofstream(bundle / "notes.txt") << "precious";
  const auto beside = run_ile("export --checkpoint " + checkpoint.string() + " --out " + bundle.string());
  EXPECT_NE(beside.status, 0);
  EXPECT_NE(beside.output.find("also holds 1 entry that ile did not write there (notes.txt)"), std::string::npos)
      << beside.output;
  EXPECT_EQ(read_text(bundle / "notes.txt"), "precious");
  EXPECT_TRUE(ile::io::is_bundle(bundle));
  fs::remove(bundle / "notes.txt");
  // What an interrupted teach leaves is the bundle's own; a look-alike name ile never writes is not.
  std::ofstream(bundle / "memory-7.h5") << "leftover";
  std::ofstream(bundle / "labels.json.tmp.123") << "leftover";
  ASSERT_EQ(run_ile("export --checkpoint " + checkpoint.string() + " --out " + bundle.string()).status, 0);
  EXPECT_FALSE(fs::exists(bundle / "memory-7.h5"));
  EXPECT_FALSE(fs::exists(bundle / "labels.json.tmp.123"));
  std::ofstream(bundle / "memory.json") << "precious";
  EXPECT_NE(run_ile("export --checkpoint " + checkpoint.string() + " --out " + bundle.string()).status, 0);
  EXPECT_EQ(read_text(bundle / "memory.json"), "precious");
  fs::remove(bundle / "memory.json");
  // --force puts the bundle there, and keeps what ile did not write beside it, named.
  const auto forced = run_ile("export --force --checkpoint " + checkpoint.string() + " --out " + out.string());
  ASSERT_EQ(forced.status, 0) << forced.output;
  EXPECT_TRUE(ile::io::is_bundle(out));
  EXPECT_FALSE(fs::exists(out / "holiday.jpg"));
  std::vector<fs::path> kept;
  for (const auto& entry : fs::directory_iterator(dir_.path()))
    if (entry.path().filename().string().rfind("photos.old.", 0) == 0) kept.push_back(entry.path());
  ASSERT_EQ(kept.size(), 1u) << forced.output;
  EXPECT_EQ(read_text(kept[0] / "holiday.jpg"), "precious");
  EXPECT_NE(forced.output.find("kept 1 entry that ile did not write there, or that appeared while it was being "
                               "replaced (holiday.jpg), in " + kept[0].string()),
            std::string::npos)
      << forced.output;
  // A bundle of an older version is ile's too: a newer ile's export replaces it (opening it is refused).
  {
    std::ifstream in(bundle / "manifest.json");
    nlohmann::json manifest = nlohmann::json::parse(in);
    manifest["version"] = ile::io::kBundleVersion - 1;
    std::ofstream(bundle / "manifest.json") << manifest.dump();
  }
  EXPECT_TRUE(ile::io::is_bundle(bundle));
  EXPECT_THROW(ile::Recognizer::open(bundle), std::runtime_error);
  const auto upgraded = run_ile("export --checkpoint " + checkpoint.string() + " --out " + bundle.string());
  ASSERT_EQ(upgraded.status, 0) << upgraded.output;
  EXPECT_NO_THROW(ile::Recognizer::open(bundle));
  // Replacing a bundle leaves nothing beside it: its old folder was exchanged with the new one, then emptied.
  std::vector<fs::path> leftovers;
  for (const auto& entry : fs::directory_iterator(dir_.path())) {
    const std::string name = entry.path().filename().string();
    if (name.find("tmp") != std::string::npos || (name.find(".old.") != std::string::npos && name != kept[0].filename()))
      leftovers.push_back(entry.path());
  }
  EXPECT_TRUE(leftovers.empty()) << leftovers.front();
  // What an ile killed while writing left beside a bundle is named at the next export, not removed.
  const fs::path interrupted = dir_.path() / (".ile-tmp-999999999-" + bundle.filename().string());
  fs::create_directories(interrupted);
  const auto named = run_ile("export --checkpoint " + checkpoint.string() + " --out " + bundle.string());
  ASSERT_EQ(named.status, 0) << named.output;
  EXPECT_NE(named.output.find(interrupted.string() + ": left by an earlier ile (process 999999999)"), std::string::npos)
      << named.output;
  EXPECT_TRUE(fs::exists(interrupted));
}

// Two writers of one bundle (a robot's node and an `ile teach`, say): the second save would drop what the first
// wrote, so it is refused, naming the change; the bundle keeps the first one's.
TEST_F(Bundle, ASaveIsRefusedWhenAnotherProcessSavedTheBundleSinceItWasRead) {
  const fs::path bundle = export_bundle(run(" --descriptor.kind raw --descriptor.size 16 --learner.variant inc"));
  const std::vector<cv::Mat> images = ile::testing::small_fashion_mnist_test_images();
  ile::Recognizer node = ile::Recognizer::open(bundle, {1});
  const fs::path view = dir_.path() / "view.png";
  cv::imwrite(view.string(), images[0]);
  const auto taught = run_ile("teach --threads 1 --bundle " + bundle.string() + " --label from-cli " + view.string());
  ASSERT_EQ(taught.status, 0) << taught.output;
  node.teach(images[1], "from-node");
  try {
    node.save();
    ADD_FAILURE() << "a save over another process's was not refused";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("changed by another process since this one read it"), std::string::npos)
        << e.what();
  }
  const std::vector<std::string> labels = ile::Recognizer::open(bundle, {1}).labels();
  EXPECT_NE(std::find(labels.begin(), labels.end(), "from-cli"), labels.end());
  EXPECT_EQ(std::find(labels.begin(), labels.end(), "from-node"), labels.end());
  // Opened again, it saves.
  ile::Recognizer again = ile::Recognizer::open(bundle, {1});
  again.teach(images[1], "from-node");
  EXPECT_NO_THROW(again.save());
  EXPECT_EQ(ile::Recognizer::open(bundle, {1}).labels().size(), labels.size() + 1);
  // An export of another checkpoint into its place is a change too.
  const auto exported = run_ile("export --checkpoint " + (dir_.path() / "run" / "checkpoints" / "step-000001.h5").string() +
                                " --out " + bundle.string());
  ASSERT_EQ(exported.status, 0) << exported.output;
  again.teach(images[2], "after-export");
  EXPECT_THROW(again.save(), std::runtime_error);
  EXPECT_TRUE(ile::io::is_bundle(bundle));
}

// A manifest whose descriptor does not fit the memory is refused at open, naming both, instead of every classify
// failing and blaming the image; an unknown distance of 0 is off, as memory.unknown_distance's.
TEST_F(Bundle, AManifestThatDoesNotFitItsMemoryIsRefusedAtOpen) {
  const fs::path bundle = export_bundle(
      run(" --descriptor.kind raw --descriptor.size 16 --learner.variant inc --memory.unknown_distance 1e-6"));
  cv::Mat far(32, 32, CV_8UC3, cv::Scalar::all(255));
  EXPECT_TRUE(ile::Recognizer::open(bundle, {1}).classify(far).unknown);  // the bundle's threshold
  EXPECT_FALSE(ile::Recognizer::open(bundle, {1, 0.0f}).classify(far).unknown);
  EXPECT_TRUE(ile::Recognizer::open(bundle, {1, 2e-6f}).classify(far).unknown);
  EXPECT_THROW(ile::Recognizer::open(bundle, {1, -1.0f}), std::invalid_argument);
  {
    std::ifstream in(bundle / "manifest.json");
    nlohmann::json manifest = nlohmann::json::parse(in);
    manifest["descriptor"]["size"] = 8;
    std::ofstream(bundle / "manifest.json") << manifest.dump();
  }
  try {
    ile::Recognizer::open(bundle, {1});
    ADD_FAILURE() << "a manifest whose descriptor does not fit the memory was accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("manifest.json: descriptor raw (size 8) describes views to "),
              std::string::npos)
        << e.what();
    EXPECT_NE(std::string(e.what()).find("values, but memory.h5 holds "), std::string::npos) << e.what();
  }
}

TEST_F(Bundle, MissingFilesAndOtherVersionsFailClearly) {
  const fs::path bundle = export_bundle(run(" --descriptor.kind raw --descriptor.size 16 --learner.variant inc"));
  const auto expect_open_error = [&](const std::string& fragment) {
    try {
      ile::Recognizer::open(bundle);
      ADD_FAILURE() << "opened";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  std::ifstream in(bundle / "manifest.json");
  nlohmann::json manifest = nlohmann::json::parse(in);
  manifest["version"] = 99;
  std::ofstream(bundle / "manifest.json") << manifest.dump();
  expect_open_error("bundle format version 99");
  expect_open_error("(a newer ile wrote it: use that ile, or export it again with this one)");
  manifest["version"] = ile::io::kBundleVersion;
  std::ofstream(bundle / "manifest.json") << manifest.dump();
  fs::remove(bundle / "memory.h5");
  expect_open_error("memory.h5: missing from the bundle");
  fs::remove(bundle / "manifest.json");
  expect_open_error("manifest.json: not found");
  const auto command = run_ile("classify --bundle " + bundle.string() + " x.png");
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("manifest.json: not found"), std::string::npos) << command.output;
  // A file where the bundle folder belongs, and a folder where the checkpoint file belongs, are called so.
  const fs::path file = dir_.path() / "bundle-file";
  std::ofstream(file) << "not a folder";
  const auto on_file = run_ile("classify --bundle " + file.string() + " x.png");
  EXPECT_NE(on_file.output.find(file.string() + ": is a file, not a bundle folder"), std::string::npos)
      << on_file.output;
  const fs::path checkpoints = dir_.path() / "run" / "checkpoints";
  const auto on_folder = run_ile("export --checkpoint " + checkpoints.string() + " --out " +
                                 (dir_.path() / "from-folder").string());
  EXPECT_NE(on_folder.status, 0);
  EXPECT_NE(on_folder.output.find(checkpoints.string() + ": is a folder, not a file"), std::string::npos)
      << on_folder.output;
}

}  // namespace
