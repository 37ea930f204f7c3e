#include "ile/runtime/cores.h"

#include <algorithm>
#include <cmath>
#include <tuple>

namespace ile::runtime {

std::vector<int> cores_to_keep(const std::vector<double>& others, const std::vector<int>& allowed,
                               const std::vector<int>& current, int here, int count) {
  const auto rank = [&](int core) {
    const double used = core >= 0 && static_cast<std::size_t>(core) < others.size() ? others[core] : 0.0;
    const bool kept = std::find(current.begin(), current.end(), core) != current.end();
    return std::make_tuple(std::lround((used - (kept ? 0.3 : 0.0)) * 10), core != here, core);
  };
  std::vector<int> cores = allowed;
  std::sort(cores.begin(), cores.end(), [&](int a, int b) { return rank(a) < rank(b); });
  cores.resize(std::min(cores.size(), static_cast<std::size_t>(std::max(0, count))));
  std::sort(cores.begin(), cores.end());
  return cores;
}

}  // namespace ile::runtime
