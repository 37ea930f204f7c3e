#pragma once
#include <vector>

// Where a process's threads run while other processes take some of the machine's cores (threads.h's
// adapt_threads).
namespace ile::runtime {

// The `count` cores of `allowed` that other processes used least (`others[core]`, in cores' worth over the last
// look; a core past its end counts as unused), in ascending order. A process whose fixed thread count outnumbers
// the cores others leave it keeps its threads there: they take turns on those cores instead of waiting at every
// barrier for a peer parked on a core another process holds, and the scheduler moves the other processes'
// threads to the rest. A core of `current` stays unless another was used by at least 0.3 of a core less (so two
// such processes that chose the same core part); among equals (to 0.1 of a core) `here`, the caller's core, and
// then the lower number come first.
std::vector<int> cores_to_keep(const std::vector<double>& others, const std::vector<int>& allowed,
                               const std::vector<int>& current, int here, int count);

}  // namespace ile::runtime
