#pragma once
#include <cstddef>
#include <functional>

namespace ile::data {

// Hears the advance of long work as (items done, items in all): the describing, finetuning and packing loops
// call it when they start (done = 0) and after each chunk or minibatch, on the thread doing the work, so it must
// be cheap. An empty one is not called.
using Progress = std::function<void(std::size_t done, std::size_t total)>;

}  // namespace ile::data
