#include "ile/dist/jobs.h"

#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <chrono>
#include <map>
#include <stdexcept>

namespace ile::dist {

namespace {

constexpr auto kBeat = std::chrono::seconds(2);
constexpr auto kPoll = std::chrono::milliseconds(500);

std::vector<std::uint8_t> bytes(const std::string& text) { return {text.begin(), text.end()}; }
std::string text(const std::vector<std::uint8_t>& bytes) { return {bytes.begin(), bytes.end()}; }

}  // namespace

struct JobQueue::Stores {
  c10::intrusive_ptr<c10d::TCPStore> queue;
  c10::intrusive_ptr<c10d::TCPStore> heartbeat;
};

JobQueue::JobQueue(const World& world, std::string queue, std::vector<std::string> jobs)
    : config_(world.config()), rank_(world.rank()), size_(world.size()), queue_(std::move(queue)),
      jobs_(std::move(jobs)), local_results_(jobs_.size()) {
  if (size_ == 1) return;
  auto client = [&] {
    c10d::TCPStoreOptions options;
    options.port = static_cast<std::uint16_t>(config_.master_port);
    options.isServer = false;
    options.waitWorkers = false;
    options.timeout = std::chrono::seconds(config_.timeout_seconds);
    return c10::make_intrusive<c10d::TCPStore>(config_.master_addr, options);
  };
  stores_ = std::make_unique<Stores>(Stores{client(), client()});
  heartbeat_ = std::thread([this, beat = key("beat/" + std::to_string(rank_))] {
    try {
      while (!stop_) {
        stores_->heartbeat->add(beat, 1);
        for (auto waited = std::chrono::milliseconds(0); waited < kBeat && !stop_; waited += kPoll)
          std::this_thread::sleep_for(kPoll);
      }
    } catch (const std::exception&) {
      // Rank 0 (the store) is gone: the queue's next call fails and says so.
    }
  });
}

JobQueue::~JobQueue() {
  stop_ = true;
  if (heartbeat_.joinable()) heartbeat_.join();
}

std::optional<std::size_t> JobQueue::take() {
  if (size_ == 1) return next_ < jobs_.size() ? std::optional<std::size_t>(next_++) : std::nullopt;
  try {
    const int64_t index = stores_->queue->add(key("next"), 1) - 1;
    if (index >= static_cast<int64_t>(jobs_.size())) return std::nullopt;
    stores_->queue->set(key("owner/" + std::to_string(index)), bytes(std::to_string(rank_)));
    return static_cast<std::size_t>(index);
  } catch (const std::exception& e) {
    throw std::runtime_error("dist: rank " + std::to_string(rank_) + " could not take a job of " + queue_ +
                             " from the store at " + config_.master_addr + ":" + std::to_string(config_.master_port) +
                             " (rank 0 gone?): " + e.what());
  }
}

void JobQueue::finish(std::size_t index, const std::string& result) {
  if (size_ == 1) {
    local_results_.at(index) = result;
    return;
  }
  stores_->queue->set(key("result/" + std::to_string(index)), bytes(result));
}

std::vector<std::string> JobQueue::results(const std::function<void(std::size_t)>& on_result) {
  std::vector<std::string> all(jobs_.size());
  if (size_ == 1) {
    for (std::size_t i = 0; i < jobs_.size(); ++i) {
      if (!local_results_[i]) throw std::logic_error("JobQueue::results: job " + jobs_[i] + " was not finished");
      all[i] = *local_results_[i];
      if (on_result) on_result(i);
    }
    return all;
  }
  c10d::TCPStore& store = *stores_->queue;
  std::vector<bool> arrived(jobs_.size(), false);
  std::size_t remaining = jobs_.size();
  // Each rank's heartbeat count and when it last moved.
  std::map<int, std::pair<int64_t, std::chrono::steady_clock::time_point>> beats;
  const auto timeout = std::chrono::seconds(config_.timeout_seconds);
  while (remaining > 0) {
    const auto now = std::chrono::steady_clock::now();
    for (std::size_t i = 0; i < jobs_.size(); ++i) {
      if (arrived[i]) continue;
      const std::string result_key = key("result/" + std::to_string(i));
      if (store.check({result_key})) {
        all[i] = text(store.get(result_key));
        arrived[i] = true;
        --remaining;
        if (on_result) on_result(i);
        continue;
      }
      const std::string owner_key = key("owner/" + std::to_string(i));
      if (!store.check({owner_key})) continue;  // taken a moment ago
      const int owner = std::stoi(text(store.get(owner_key)));
      const int64_t beat = store.add(key("beat/" + std::to_string(owner)), 0);
      auto [seen, changed] = beats.try_emplace(owner, beat, now).first->second;
      if (beat != seen) {
        beats[owner] = {beat, now};
      } else if (now - changed > timeout) {
        throw std::runtime_error("dist: rank " + std::to_string(owner) + " has been silent for more than " +
                                 std::to_string(config_.timeout_seconds) + " s (dist.timeout) while running job " +
                                 std::to_string(i + 1) + "/" + std::to_string(jobs_.size()) + " of " + queue_ +
                                 " (" + jobs_[i] + "): it died or hung");
      }
    }
    if (remaining > 0) std::this_thread::sleep_for(kPoll);
  }
  return all;
}

}  // namespace ile::dist
