#pragma once
#include "ile/dist/world.h"

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

// Independent jobs (ablation variants, seeds, folds) shared by the ranks of a world: a rank that is free takes
// the next job from a counter in the world's store, so a fast rank takes more. The jobs are numbered in the
// order one process would run them, and each job's result is the same whoever runs it.
namespace ile::dist {

class JobQueue {
 public:
  // `world` is a world that connect() returned (not the process's world: each job runs on one rank alone),
  // or a world of one, which takes every job itself in order; it must outlive the queue, whose results()
  // watches the ranks' heartbeats in it. `jobs` names each job for errors and logs.
  JobQueue(const World& world, std::string queue, std::vector<std::string> jobs);
  ~JobQueue();
  JobQueue(const JobQueue&) = delete;
  JobQueue& operator=(const JobQueue&) = delete;

  // The next job nobody has taken, or nullopt when all are taken.
  std::optional<std::size_t> take();
  // This rank's result of job `index` (any text, e.g. a results.json document).
  void finish(std::size_t index, const std::string& result);
  // Every job's result in job order, once all are finished (call after take() returned nullopt). A rank that
  // runs a job and whose heartbeat stops for dist.timeout seconds makes this throw std::runtime_error naming
  // the rank and its job. `on_result(index)` is called as each result arrives.
  std::vector<std::string> results(const std::function<void(std::size_t)>& on_result = {});

 private:
  std::string key(const std::string& name) const { return "jobs/" + queue_ + "/" + name; }
  struct Store;

  const World& world_;
  std::string queue_;
  std::vector<std::string> jobs_;
  // With several ranks: a client of the world's store.
  std::unique_ptr<Store> store_;
  // With one rank: the next job and the results, here.
  std::size_t next_ = 0;
  std::vector<std::optional<std::string>> local_results_;
};

}  // namespace ile::dist
