#include "ile/descriptors/bow_orb.h"

#include "ile/vision/image.h"

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <utility>

namespace ile::descriptors {
namespace {

constexpr int kOrbBytes = 32;
constexpr int kOrbBits = kOrbBytes * 8;
constexpr const char* kFormatTag = "ile-orb-vocabulary";
constexpr int kFormatVersion = 1;
constexpr const char* kCentersRule = "centers must be a non-empty CV_32F matrix with 256 columns";
static_assert(kOrbBits == 256);
// ORB's default patch (31 px) suits the default 128 px side; smaller sides get proportionally smaller
// patches so that the border ORB skips does not swallow the whole image.
constexpr int kDefaultPatchSize = 31;
constexpr int kMinSide = 32;
constexpr int kKmeansAttempts = 3;
constexpr int kKmeansIterations = 10;

void check_side(int side) {
  if (side < kMinSide) {
    throw std::invalid_argument("bow_orb descriptor: side must be at least " + std::to_string(kMinSide) +
                                ", got " + std::to_string(side));
  }
}

void check_orb_descriptors(const cv::Mat& orb_descriptors) {
  if (!orb_descriptors.empty() && (orb_descriptors.type() != CV_8U || orb_descriptors.cols != kOrbBytes)) {
    throw std::invalid_argument("ORB descriptors must be CV_8U with " + std::to_string(kOrbBytes) +
                                " columns");
  }
}

// One 0/1 float per bit, so that squared Euclidean distance between rows equals Hamming distance.
cv::Mat unpack_bits(const cv::Mat& orb_descriptors) {
  cv::Mat bits(orb_descriptors.rows, kOrbBits, CV_32F);
  for (int r = 0; r < orb_descriptors.rows; ++r) {
    const std::uint8_t* bytes = orb_descriptors.ptr<std::uint8_t>(r);
    float* out = bits.ptr<float>(r);
    for (int b = 0; b < kOrbBytes; ++b) {
      for (int bit = 0; bit < 8; ++bit) *out++ = static_cast<float>((bytes[b] >> bit) & 1);
    }
  }
  return bits;
}

bool are_valid_centers(const cv::Mat& centers) {
  return !centers.empty() && centers.type() == CV_32F && centers.cols == kOrbBits;
}

std::runtime_error vocabulary_error(const std::filesystem::path& file, const std::string& problem) {
  return std::runtime_error("ORB vocabulary " + file.string() + ": " + problem);
}

}  // namespace

OrbVocabulary::OrbVocabulary(cv::Mat centers) : centers_(std::move(centers)) {
  if (!are_valid_centers(centers_)) {
    throw std::invalid_argument(std::string("ORB vocabulary: ") + kCentersRule);
  }
}

OrbVocabulary OrbVocabulary::build(const std::vector<cv::Mat>& images, int words, int side, unsigned seed) {
  std::vector<cv::Mat> per_image;
  per_image.reserve(images.size());
  for (const cv::Mat& image : images) per_image.push_back(orb_features(image, side));
  cv::Mat features(0, kOrbBytes, CV_8U);
  if (!per_image.empty()) cv::vconcat(per_image, features);
  return from_features(features, words, seed);
}

OrbVocabulary OrbVocabulary::from_features(const cv::Mat& orb_descriptors, int words, unsigned seed) {
  check_orb_descriptors(orb_descriptors);
  if (words < 1) throw std::invalid_argument("ORB vocabulary: words must be positive");
  if (orb_descriptors.rows < words) {
    throw std::invalid_argument("ORB vocabulary: only " + std::to_string(orb_descriptors.rows) +
                                " ORB features for " + std::to_string(words) +
                                " words; use more images or fewer words");
  }
  // cv::kmeans draws its initial centres from the thread's default generator.
  cv::theRNG() = cv::RNG(seed);
  cv::Mat labels;
  cv::Mat centers;
  cv::kmeans(unpack_bits(orb_descriptors), words, labels,
             cv::TermCriteria(cv::TermCriteria::MAX_ITER, kKmeansIterations, 0), kKmeansAttempts,
             cv::KMEANS_PP_CENTERS, centers);
  return OrbVocabulary(centers);
}

OrbVocabulary OrbVocabulary::load(const std::filesystem::path& file) {
  // Checked up front so that OpenCV does not log its own error line before ours.
  if (!std::filesystem::is_regular_file(file)) throw vocabulary_error(file, "not an existing file");
  try {
    cv::FileStorage storage(file.string(), cv::FileStorage::READ);
    if (!storage.isOpened()) throw vocabulary_error(file, "cannot open the file");
    std::string format;
    storage["format"] >> format;
    if (format != kFormatTag) throw vocabulary_error(file, "not written by `ile vocab build`");
    int version = 0;
    storage["version"] >> version;
    if (version != kFormatVersion) {
      throw vocabulary_error(file, "unsupported version " + std::to_string(version) + " (expected " +
                                       std::to_string(kFormatVersion) + ")");
    }
    cv::Mat centers;
    storage["centers"] >> centers;
    if (!are_valid_centers(centers)) throw vocabulary_error(file, kCentersRule);
    return OrbVocabulary(centers);
  } catch (const cv::Exception& error) {
    // OpenCV's parser messages name neither the file nor what was being read.
    throw vocabulary_error(file, "unreadable (" + error.err + ")");
  }
}

void OrbVocabulary::save(const std::filesystem::path& file) const {
  cv::FileStorage storage(file.string(), cv::FileStorage::WRITE | cv::FileStorage::FORMAT_YAML);
  if (!storage.isOpened()) throw vocabulary_error(file, "cannot open the file for writing");
  storage << "format" << kFormatTag << "version" << kFormatVersion << "centers" << centers_;
}

std::vector<int> OrbVocabulary::assign(const cv::Mat& orb_descriptors) const {
  check_orb_descriptors(orb_descriptors);
  if (orb_descriptors.empty()) return {};
  if (centers_.empty()) throw std::logic_error("ORB vocabulary: assign on an empty vocabulary");
  // |x - c|^2 = |x|^2 - 2 x.c + |c|^2, and |x|^2 is the same for every centre.
  cv::Mat products;
  cv::gemm(unpack_bits(orb_descriptors), centers_, 1.0, cv::noArray(), 0.0, products, cv::GEMM_2_T);
  cv::Mat center_norms;
  cv::reduce(centers_.mul(centers_), center_norms, 1, cv::REDUCE_SUM);
  std::vector<int> nearest(static_cast<std::size_t>(orb_descriptors.rows));
  for (int r = 0; r < products.rows; ++r) {
    const float* product = products.ptr<float>(r);
    float best_distance = center_norms.at<float>(0) - 2.0f * product[0];
    int best_word = 0;
    for (int w = 1; w < products.cols; ++w) {
      const float distance = center_norms.at<float>(w) - 2.0f * product[w];
      if (distance < best_distance) {
        best_distance = distance;
        best_word = w;
      }
    }
    nearest[static_cast<std::size_t>(r)] = best_word;
  }
  return nearest;
}

cv::Mat orb_features(const cv::Mat& image, int side) {
  check_side(side);
  const int patch_size = std::min(kDefaultPatchSize, side / 4);
  cv::Ptr<cv::ORB> orb = cv::ORB::create();
  orb->setEdgeThreshold(patch_size);
  orb->setPatchSize(patch_size);
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
  orb->detectAndCompute(vision::resize_square(vision::to_gray(image), side), cv::noArray(), keypoints,
                        descriptors);
  if (descriptors.empty()) return cv::Mat(0, kOrbBytes, CV_8U);
  return descriptors;
}

BowOrbDescriptor::BowOrbDescriptor(OrbVocabulary vocabulary, int side)
    : vocabulary_(std::move(vocabulary)), side_(side) {
  if (vocabulary_.words() == 0) throw std::invalid_argument("bow_orb descriptor: empty vocabulary");
  check_side(side_);
}

Matrix BowOrbDescriptor::describe(const std::vector<cv::Mat>& images) {
  Matrix descriptors = Matrix::Zero(static_cast<Eigen::Index>(images.size()), vocabulary_.words());
  for (std::size_t i = 0; i < images.size(); ++i) {
    const cv::Mat features = orb_features(images[i], side_);
    if (features.rows == 0) continue;
    const auto row = static_cast<Eigen::Index>(i);
    for (int word : vocabulary_.assign(features)) descriptors(row, word) += 1.0f;
    descriptors.row(row) /= static_cast<float>(features.rows);
  }
  return descriptors;
}

}  // namespace ile::descriptors
