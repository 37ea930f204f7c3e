#include "ile/data/stream.h"

#include "ile/data/error.h"
#include "ile/data/image_pack.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <system_error>

namespace ile::data {
namespace {

// Turns an origin such as "manifest.csv:12" back into file and line, so decode errors point where the
// sample was declared; an origin without a trailing line number is a file as a whole.
InputError origin_error(const Sample& sample, const std::string& message) {
  const std::string& origin = sample.origin.empty() ? sample.path : sample.origin;
  const std::size_t colon = origin.rfind(':');
  if (colon != std::string::npos && colon + 1 < origin.size() &&
      std::all_of(origin.begin() + colon + 1, origin.end(),
                  [](unsigned char c) { return std::isdigit(c); })) {
    return InputError(origin.substr(0, colon), std::stoul(origin.substr(colon + 1)), message);
  }
  return InputError(origin, 0, message);
}

}  // namespace

int LabelSet::id(const std::string& name) {
  const auto [it, inserted] = ids_.try_emplace(name, static_cast<int>(names_.size()));
  if (inserted) names_.push_back(name);
  return it->second;
}

cv::Mat load_image(const Sample& sample) {
  if (!sample.image.empty()) return sample.image;
  if (sample.pack) return sample.pack->read(sample.path);
  // A FIFO or device would block or never end: only regular files are read.
  std::error_code error_code;
  const auto status = std::filesystem::status(sample.path, error_code);
  if (!std::filesystem::exists(status)) throw origin_error(sample, "image " + sample.path + " not found");
  if (!std::filesystem::is_regular_file(status))
    throw origin_error(sample, "image " + sample.path + " is not a regular file");
  // IMREAD_UNCHANGED keeps gray images single-channel; IMREAD_COLOR would triple them.
  cv::Mat image;
  try {
    image = cv::imread(sample.path, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception& error) {  // OpenCV refuses some damaged or huge images by an assertion
    throw origin_error(sample, "cannot decode image " + sample.path + ": " + error.err);
  }
  if (image.empty()) throw origin_error(sample, "cannot decode image " + sample.path);
  if (image.total() > kMaxImagePixels)
    throw origin_error(sample, "image " + sample.path + " has " + std::to_string(image.cols) + " x " +
                                   std::to_string(image.rows) + " pixels, more than ILE's limit of " +
                                   std::to_string(kMaxImagePixels / (1 << 20)) + " Mpx");
  if (image.depth() != CV_8U) {
    throw origin_error(
        sample, "image " + sample.path + " is not 8-bit; 16-bit and floating-point images are not supported");
  }
  switch (image.channels()) {
    case 1:
    case 3:
      return image;
    case 2: {  // gray + alpha
      cv::Mat gray;
      cv::extractChannel(image, gray, 0);
      return gray;
    }
    case 4: {  // BGR + alpha
      cv::Mat bgr(image.size(), CV_8UC3);
      const int bgr_channels[] = {0, 0, 1, 1, 2, 2};
      cv::mixChannels(&image, 1, &bgr, 1, bgr_channels, 3);
      return bgr;
    }
    default:
      throw origin_error(sample, "image " + sample.path + " has " + std::to_string(image.channels()) +
                                     " channels; expected 1 (gray) or 3 (colour)");
  }
}

cv::Mat load_image(const std::string& path) {
  Sample sample;
  sample.path = path;
  sample.origin = path;
  return load_image(sample);
}

void load_images(Batch& batch) {
  for (Sample& sample : batch) {
    if (sample.image.empty()) sample.image = load_image(sample);
  }
}

std::size_t count_train_samples(const Stream& stream) {
  std::size_t count = 0;
  for (const Batch& batch : stream.train_batches) count += batch.size();
  return count;
}

}  // namespace ile::data
