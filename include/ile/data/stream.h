#pragma once
#include <opencv2/core/mat.hpp>

#include <cstdint>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

namespace ile::data {

class ImagePack;

// One training or test view. `image` is decoded on demand when the stream keeps only its path.
struct Sample {
  cv::Mat image;          // uint8, 1 or 3 channels (BGR, as OpenCV decodes); empty until loaded
  std::string path;       // file to decode when `image` is empty; with `pack`, the image's path in the pack
  std::shared_ptr<const ImagePack> pack;  // set when the image is read from a pack instead of a file
  std::string origin;     // where the sample was declared, e.g. "manifest.csv:12" or "t10k-images #7"
  int label = -1;         // index into Stream::label_names
  int group = -1;         // user or session id, -1 if unknown
  int object = -1;        // object id, -1 if unknown
};

// Maps label names to dense ids in order of first appearance; the set of labels is unbounded.
class LabelSet {
 public:
  int id(const std::string& name);  // adds the name if new
  const std::vector<std::string>& names() const { return names_; }
  std::size_t size() const { return names_.size(); }

 private:
  std::vector<std::string> names_;
  std::unordered_map<std::string, int> ids_;
};

using Batch = std::vector<Sample>;

// An ordered list of training batches plus one test set: the unit that every protocol produces.
struct Stream {
  std::vector<Batch> train_batches;
  Batch test;
  std::vector<std::string> label_names;
  std::vector<std::string> group_names;  // indexed by Sample::group, empty when samples carry no group
  std::string description;  // one line for logs and results
};

// Larger images are refused: no view of an object needs them, and decoding one would take gigabytes.
inline constexpr std::size_t kMaxImagePixels = std::size_t{64} << 20;

// Returns the sample's image, decoding `path` (or reading it from `pack`) when needed; throws InputError
// naming `origin` on failure (undecodable, not 8-bit, or over kMaxImagePixels).
cv::Mat load_image(const Sample& sample);
// The image file at `path`, decoded as a sample is (gray stays gray); its errors name the path.
cv::Mat load_image(const std::string& path);

// Decodes every image of the batch that is not in memory yet.
void load_images(Batch& batch);

std::size_t count_train_samples(const Stream& stream);

}  // namespace ile::data
