#pragma once
#include <chrono>

// The one timer of every stage (data is the lowest that times work): seconds on the steady clock.
namespace ile {

inline double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace ile
