#include "ile/learner/view_store.h"

#include <algorithm>
#include <stdexcept>
#include <string>

namespace ile::learner {

std::uint64_t ViewStore::add(const cv::Mat& image, int label) {
  const std::uint64_t id = next_id_++;
  // clone: a view must not alias a caller's buffer that may be reused.
  views_.emplace(id, View{image.clone(), label});
  bytes_ += image.total() * image.elemSize();
  return id;
}

void ViewStore::erase(std::uint64_t id) {
  const auto it = views_.find(id);
  if (it == views_.end()) throw std::out_of_range("no stored view " + std::to_string(id));
  bytes_ -= it->second.image.total() * it->second.image.elemSize();
  views_.erase(it);
}

const ViewStore::View& ViewStore::at(std::uint64_t id) const {
  const auto it = views_.find(id);
  if (it == views_.end()) throw std::out_of_range("no stored view " + std::to_string(id));
  return it->second;
}

std::vector<std::uint64_t> ViewStore::ids() const {
  std::vector<std::uint64_t> ids;
  ids.reserve(views_.size());
  for (const auto& [id, view] : views_) ids.push_back(id);
  std::sort(ids.begin(), ids.end());
  return ids;
}

void ViewStore::restore(std::uint64_t next_id, std::vector<std::pair<std::uint64_t, View>> views) {
  views_.clear();
  bytes_ = 0;
  for (auto& [id, view] : views) {
    if (id >= next_id) throw std::invalid_argument("view id " + std::to_string(id) + " is not below the next id");
    bytes_ += view.image.total() * view.image.elemSize();
    if (!views_.emplace(id, std::move(view)).second) throw std::invalid_argument("duplicate view id " + std::to_string(id));
  }
  next_id_ = next_id;
}

}  // namespace ile::learner
