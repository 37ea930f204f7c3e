#pragma once
#include <cstddef>
#include <functional>

namespace ile::data {

// Hears the advance of long work as (items done, items in all), on the thread doing the work (or under the
// worker's lock), so it must be cheap. Describing and finetuning call it when they start (done = 0) and after
// each chunk, minibatch or (phase 1's head) epoch; packing and synth-core50 after each image. An empty one is
// not called.
using Progress = std::function<void(std::size_t done, std::size_t total)>;

}  // namespace ile::data
