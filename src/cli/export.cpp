#include "commands.h"
#include "options.h"
#include "progress.h"

#include "ile/data/label.h"
#include "ile/data/stream.h"
#include "ile/io/bundle.h"
#include "ile/io/csv.h"
#include "ile/io/recognizer.h"

#include <opencv2/core.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>
#include <optional>

// The robot pipeline's side: export a checkpoint as a bundle, classify and teach with it.
namespace ile::cli {

namespace {

namespace fs = std::filesystem;

// Runs `use` on the image at `path`; its errors then name the path too.
template <typename Use>
auto with_image(const std::string& path, Use&& use) {
  const cv::Mat image = data::load_image(path);  // names the path itself
  try {
    return use(image);
  } catch (const std::exception& e) {
    throw std::runtime_error(path + ": " + e.what());
  }
}

}  // namespace

void add_export_commands(CLI::App& app) {
  auto* export_command = app.add_subcommand("export", "write a checkpoint as a bundle for the robot pipeline");
  auto checkpoint = std::make_shared<fs::path>();
  auto out = std::make_shared<fs::path>();
  export_command->add_option("--checkpoint", *checkpoint, "checkpoint file (output.dir/checkpoints/step-N.h5)")->required();
  export_command->add_option("--out", *out, "bundle folder to write (an earlier bundle there is replaced)")->required();
  auto force = std::make_shared<bool>(false);
  add_force_flag(*export_command, *force);
  auto with_views = std::make_shared<bool>(false);
  export_command->add_flag("--with-views", *with_views,
                           "also write the views the memory's clusters came from (views.h5) and the run's finetune "
                           "settings, so that the bundle can retrain itself (`ile retrain`, Recognizer::retrain); CNN "
                           "descriptors only");
  export_command->callback([checkpoint, out, force, with_views] {
    const io::Checkpoint c = io::read_checkpoint(*checkpoint);
    nlohmann::json manifest;
    try {
      manifest = io::export_bundle(c, *out, *force, *with_views);
    } catch (const std::invalid_argument& e) {
      throw CLI::ValidationError("--with-views", e.what());
    }
    spdlog::info("wrote bundle {}: {} after {} batches, {} clusters, {} labels, descriptor {}{}", out->string(),
                 c.variant, c.record.steps.size(), c.memory.clusters.size(), c.label_names.size(),
                 manifest["descriptor"]["kind"].get<std::string>(), *with_views ? ", with their views" : "");
  });

  auto* classify = app.add_subcommand("classify", "classify images with a bundle: CSV (RFC 4180) of path, label, confidence, distance; "
                                 "a bad image is reported on stderr and makes the exit status 1");
  auto bundle = std::make_shared<fs::path>();
  auto images = std::make_shared<std::vector<std::string>>();
  auto threads = std::make_shared<int>(0);
  classify->add_option("--bundle", *bundle, "bundle folder from `ile export`")->required();
  classify->add_option("images", *images, "image files")->required();
  add_inference_threads_option(*classify, *threads);
  classify->callback([bundle, images, threads] {
    Recognizer recognizer = Recognizer::open(*bundle, {*threads});
    std::printf("%s", io::csv_record({"path", "label", "confidence", "distance"}).c_str());
    std::size_t failed = 0;
    for (const std::string& path : *images) {
      try {
        const Recognition r = with_image(path, [&](const cv::Mat& image) { return recognizer.classify(image); });
        std::printf("%s", io::csv_record({path, r.label, fmt::format("{:.3f}", r.confidence),
                                          fmt::format("{:.6f}", r.distance)})
                              .c_str());
      } catch (const std::exception& e) {  // the other images are still classified
        spdlog::error("{}", e.what());
        ++failed;
      }
    }
    if (failed > 0) throw std::runtime_error(std::to_string(failed) + " of " + std::to_string(images->size()) +
                                             " image(s) could not be classified");
  });

  auto* teach = app.add_subcommand("teach", "insert images as views of a label into a bundle (no retraining)");
  auto label = std::make_shared<std::string>();
  teach->add_option("--bundle", *bundle, "bundle folder from `ile export`")->required();
  teach->add_option("--label", *label, "the images' label; a new one is added")->required();
  teach->add_option("images", *images, "image files")->required();
  add_inference_threads_option(*teach, *threads);
  teach->callback([bundle, label, images, threads] {
    try {
      data::check_label(*label);
    } catch (const std::invalid_argument& e) {
      throw CLI::ValidationError("--label", e.what());
    }
    Recognizer recognizer = Recognizer::open(*bundle, {*threads});
    for (const std::string& path : *images)
      with_image(path, [&](const cv::Mat& image) { recognizer.teach(image, *label); });
    recognizer.save();
    spdlog::info("taught {} view(s) of '{}'; {} labels; saved {}", images->size(), *label, recognizer.labels().size(),
                 bundle->string());
  });

  auto* retrain = app.add_subcommand("retrain", "retrain a bundle exported --with-views on its views (thesis Ch. 8's "
                                     "two-phase finetune), re-embed its memory and save it with the next model version");
  auto head_epochs = std::make_shared<std::optional<int>>();
  auto all_epochs = std::make_shared<std::optional<int>>();
  auto retrain_threads = std::make_shared<int>(1);
  auto quiet = std::make_shared<bool>(false);
  retrain->add_option("--bundle", *bundle, "bundle folder from `ile export --with-views`")->required();
  retrain->add_option("--head-epochs", *head_epochs, "phase 1 epochs (default: the bundle's train.head_epochs)")
      ->check(CLI::Range(0, 100000));
  retrain->add_option("--all-epochs", *all_epochs, "phase 2 epochs (default: the bundle's train.all_epochs)")
      ->check(CLI::Range(0, 100000));
  retrain->add_option("--threads", *retrain_threads, "compute threads of the retrain")->capture_default_str()
      ->check(CLI::Range(1, runtime::kMostThreads));
  retrain->add_flag("--quiet", *quiet, "no progress line");
  retrain->callback([bundle, head_epochs, all_epochs, retrain_threads, quiet] {
    Recognizer recognizer = Recognizer::open(*bundle, {*retrain_threads});
    if (!recognizer.has_views())
      throw std::runtime_error(bundle->string() + " holds no views: export it with --with-views");
    ProgressLine line(*quiet);
    const RetrainOutcome outcome = recognizer.retrain(
        {*head_epochs, *all_epochs, *retrain_threads}, [&line](const RetrainProgress& p) {
          line.show(fmt::format("retrain: {} {:.0f} %, ETA {}", p.phase, 100 * p.progress,
                                format_duration(p.eta_seconds)));
          return true;
        }).get();
    line.clear();
    recognizer.save();
    spdlog::info("retrained {} on {} views in {:.1f} s: model version {}; saved", bundle->string(), outcome.views,
                 outcome.seconds, outcome.model_version);
  });
}

}  // namespace ile::cli
