#include "commands.h"
#include "options.h"

#include "ile/data/stream.h"
#include "ile/descriptors/bow_orb.h"
#include "ile/experiment/spec.h"
#include "ile/io/output.h"

#include <opencv2/core.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace ile::cli {
namespace {

namespace fs = std::filesystem;

struct VocabBuildOptions {
  std::vector<std::string> images;
  int words = 1000;
  int side = descriptors::BowOrbDescriptor::kDefaultSide;
  unsigned seed = 0;
  std::string out;
  bool force = false;
};

bool is_vocabulary(const fs::path& file) {
  try {
    descriptors::OrbVocabulary::load(file);
    return true;
  } catch (const std::exception&) {
    return false;
  }
}

bool has_image_extension(const fs::path& file) {
  std::string extension = file.extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return extension == ".png" || extension == ".jpg" || extension == ".jpeg" || extension == ".bmp";
}

// Files are taken as given; folders contribute their image files, recursively and sorted, so that the
// vocabulary does not depend on the order the file system lists them.
std::vector<fs::path> collect_image_files(const std::vector<std::string>& inputs) {
  std::vector<fs::path> files;
  for (const std::string& input : inputs) {
    if (!fs::is_directory(input)) {
      files.emplace_back(input);
      continue;
    }
    std::vector<fs::path> folder_files;
    for (const fs::directory_entry& entry : fs::recursive_directory_iterator(input)) {
      if (entry.is_regular_file() && has_image_extension(entry.path())) folder_files.push_back(entry.path());
    }
    std::sort(folder_files.begin(), folder_files.end());
    files.insert(files.end(), folder_files.begin(), folder_files.end());
  }
  return files;
}

void build_vocabulary(const VocabBuildOptions& options) {
  io::StagedOutput out(options.out, {"an ORB vocabulary", false, is_vocabulary, {}}, options.force);
  const std::vector<fs::path> files = collect_image_files(options.images);
  if (files.empty()) throw std::runtime_error("vocab build: no .png, .jpg, .jpeg or .bmp image found");
  spdlog::info("vocab build: extracting ORB features from {} images at {}x{}", files.size(), options.side,
               options.side);

  // Features are gathered image by image so that only they, not the decoded images, stay in memory.
  std::vector<cv::Mat> per_image;
  per_image.reserve(files.size());
  std::size_t images_without_keypoints = 0;
  for (const fs::path& file : files) {
    data::Sample sample;
    sample.path = file.string();
    per_image.push_back(descriptors::orb_features(data::load_image(sample), options.side));
    if (per_image.back().rows == 0) ++images_without_keypoints;
  }
  cv::Mat features;
  cv::vconcat(per_image, features);
  spdlog::info("vocab build: {} ORB features ({} images without keypoints); clustering into {} words",
               features.rows, images_without_keypoints, options.words);

  const auto vocabulary = descriptors::OrbVocabulary::from_features(features, options.words, options.seed);
  vocabulary.save(out.path());
  out.commit();
  spdlog::info("vocab build: wrote {} words to {}", vocabulary.words(), options.out);
}

}  // namespace

void add_vocab_command(CLI::App& app) {
  CLI::App* vocab = app.add_subcommand("vocab", "Visual vocabularies for the bow_orb descriptor");
  vocab->require_subcommand(1);

  auto options = std::make_shared<VocabBuildOptions>();
  CLI::App* build = vocab->add_subcommand(
      "build",
      "Learn ORB visual words by k-means. Build them on a separate dataset, never on the stream to be "
      "learned (the thesis used the Washington RGB-D dataset), so that the descriptor does not see the "
      "test data in advance.");
  build->add_option("--images", options->images, "Image files or folders (searched recursively)")
      ->required()
      ->check(CLI::ExistingPath);
  build->add_option("--words", options->words, "Number of visual words")
      ->capture_default_str()
      ->check(count_within(1, 1e9));
  build->add_option("--size", options->side, "Side images are resized to before ORB; give bow_orb the same")
      ->check(count_within(16, 4096))
      ->capture_default_str();
  build->add_option("--seed", options->seed, "Seed of the k-means initialisation")
      ->check(count_within(0, experiment::kMaxSeed))
      ->capture_default_str();
  build->add_option("--out", options->out, "Vocabulary file to write (.yml, or .yml.gz to compress)")
      ->required();
  add_force_flag(*build, options->force);
  build->callback([options] { build_vocabulary(*options); });
}

}  // namespace ile::cli
