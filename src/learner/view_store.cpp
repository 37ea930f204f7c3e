#include "ile/learner/view_store.h"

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

}  // namespace ile::learner
