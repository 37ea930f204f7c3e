#pragma once
#include <opencv2/core/mat.hpp>

#include <cstdint>
#include <unordered_map>
#include <utility>
#include <vector>

namespace ile::learner {

// The views behind the memory's clusters, kept as uint8 images exactly as they arrived: they are what
// retraining trains on and what re-embedding describes again.
class ViewStore {
 public:
  struct View {
    cv::Mat image;
    int label;
  };

  std::uint64_t add(const cv::Mat& image, int label);  // returns the new view id
  void erase(std::uint64_t id);                         // throws std::out_of_range if absent
  const View& at(std::uint64_t id) const;               // throws std::out_of_range if absent
  bool contains(std::uint64_t id) const { return views_.count(id) != 0; }
  std::size_t size() const { return views_.size(); }
  std::size_t bytes() const { return bytes_; }  // pixel bytes of every stored view

  std::vector<std::uint64_t> ids() const;  // sorted
  std::uint64_t next_id() const { return next_id_; }
  // Replaces the contents, e.g. from a checkpoint; every id must be below `next_id`.
  void restore(std::uint64_t next_id, std::vector<std::pair<std::uint64_t, View>> views);

 private:
  std::unordered_map<std::uint64_t, View> views_;
  std::uint64_t next_id_ = 0;
  std::size_t bytes_ = 0;
};

}  // namespace ile::learner
