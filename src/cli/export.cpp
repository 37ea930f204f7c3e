#include "commands.h"
#include "options.h"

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
  export_command->callback([checkpoint, out, force] {
    const io::Checkpoint c = io::read_checkpoint(*checkpoint);
    const nlohmann::json manifest = io::export_bundle(c, *out, *force);
    spdlog::info("wrote bundle {}: {} after {} batches, {} clusters, {} labels, descriptor {}", out->string(),
                 c.variant, c.record.steps.size(), c.memory.clusters.size(), c.label_names.size(),
                 manifest["descriptor"]["kind"].get<std::string>());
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
}

}  // namespace ile::cli
