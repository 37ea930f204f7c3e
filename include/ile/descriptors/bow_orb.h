#pragma once
#include "ile/descriptors/descriptor.h"

#include <filesystem>

namespace ile::descriptors {

// A visual vocabulary for ORB: k-means centres in the 256-dimensional space of unpacked ORB bits, where
// squared Euclidean distance equals Hamming distance. Saved with cv::FileStorage.
class OrbVocabulary {
 public:
  OrbVocabulary() = default;
  explicit OrbVocabulary(cv::Mat centers);  // CV_32F, words x 256

  // Learns `words` words by k-means over the ORB features of `images` (seeded, deterministic).
  static OrbVocabulary build(const std::vector<cv::Mat>& images, int words, int side, unsigned seed);
  // The same from already extracted `orb_features` rows (CV_8U, n x 32), e.g. gathered image by image.
  static OrbVocabulary from_features(const cv::Mat& orb_descriptors, int words, unsigned seed);
  static OrbVocabulary load(const std::filesystem::path& file);  // throws naming the file
  void save(const std::filesystem::path& file) const;

  int words() const { return centers_.rows; }
  const cv::Mat& centers() const { return centers_; }
  // Index of the nearest word for each row of `orb_descriptors` (CV_8U, n x 32).
  std::vector<int> assign(const cv::Mat& orb_descriptors) const;

 private:
  cv::Mat centers_;
};

// Extracts ORB features of the gray patch resized to side x side (CV_8U, n x 32; n may be 0).
cv::Mat orb_features(const cv::Mat& image, int side);

// Thesis eq. 6.1: BOW_ORB = [t_1 ... t_W], t_w = n_wp / n_k; all zeros when no keypoint is found.
class BowOrbDescriptor : public Descriptor {
 public:
  static constexpr int kDefaultSide = 128;
  BowOrbDescriptor(OrbVocabulary vocabulary, int side = kDefaultSide);
  std::string name() const override { return "bow_orb"; }
  Matrix describe(const std::vector<cv::Mat>& images) override;

 private:
  OrbVocabulary vocabulary_;
  int side_;
};

}  // namespace ile::descriptors
