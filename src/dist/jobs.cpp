#include "ile/dist/jobs.h"

#include "store.h"

#include <chrono>
#include <map>
#include <stdexcept>
#include <thread>

namespace ile::dist {

namespace {

constexpr auto kPoll = std::chrono::milliseconds(500);

std::vector<std::uint8_t> bytes(const std::string& text) { return {text.begin(), text.end()}; }
std::string text(const std::vector<std::uint8_t>& bytes) { return {bytes.begin(), bytes.end()}; }

}  // namespace

struct JobQueue::Store {
  c10::intrusive_ptr<c10d::Store> client;
};

JobQueue::JobQueue(const World& world, std::string queue, std::vector<std::string> jobs)
    : world_(world), queue_(std::move(queue)), jobs_(std::move(jobs)), local_results_(jobs_.size()) {
  if (world_.size() == 1) return;
  store_ = std::make_unique<Store>(Store{store_client(world_.config())});
}

JobQueue::~JobQueue() = default;

std::optional<std::size_t> JobQueue::take() {
  if (world_.size() == 1) return next_ < jobs_.size() ? std::optional<std::size_t>(next_++) : std::nullopt;
  try {
    const int64_t index = store_->client->add(key("next"), 1) - 1;
    if (index >= static_cast<int64_t>(jobs_.size())) return std::nullopt;
    store_->client->set(key("owner/" + std::to_string(index)), bytes(std::to_string(world_.rank())));
    return static_cast<std::size_t>(index);
  } catch (const std::exception& e) {
    const WorldConfig& config = world_.config();
    throw std::runtime_error("dist: rank " + std::to_string(world_.rank()) + " could not take a job of " + queue_ +
                             " from the store at " + config.master_addr + ":" + std::to_string(config.master_port) +
                             " (rank 0 gone?): " + error_text(e));
  }
}

void JobQueue::finish(std::size_t index, const std::string& result) {
  if (world_.size() == 1) {
    local_results_.at(index) = result;
    return;
  }
  store_->client->set(key("result/" + std::to_string(index)), bytes(result));
}

std::vector<std::string> JobQueue::results(const std::function<void(std::size_t)>& on_result) {
  std::vector<std::string> all(jobs_.size());
  if (world_.size() == 1) {
    for (std::size_t i = 0; i < jobs_.size(); ++i) {
      if (!local_results_[i]) throw std::logic_error("JobQueue::results: job " + jobs_[i] + " was not finished");
      all[i] = *local_results_[i];
      if (on_result) on_result(i);
    }
    return all;
  }
  c10d::Store& store = *store_->client;
  std::vector<bool> arrived(jobs_.size(), false);
  std::size_t remaining = jobs_.size();
  // Each rank's heartbeat count and when it last moved.
  std::map<int, std::pair<int64_t, std::chrono::steady_clock::time_point>> beats;
  const int timeout_seconds = world_.config().timeout_seconds;
  const auto timeout = std::chrono::seconds(timeout_seconds);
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
      const int64_t beat = world_.heartbeats(owner);
      auto [seen, changed] = beats.try_emplace(owner, beat, now).first->second;
      if (beat != seen) {
        beats[owner] = {beat, now};
      } else if (now - changed > timeout) {
        throw std::runtime_error("dist: rank " + std::to_string(owner) + " has been silent for more than " +
                                 std::to_string(timeout_seconds) + " s (dist.timeout) while running job " +
                                 std::to_string(i + 1) + "/" + std::to_string(jobs_.size()) + " of " + queue_ +
                                 " (" + jobs_[i] + "): it died or hung");
      }
    }
    if (remaining > 0) std::this_thread::sleep_for(kPoll);
  }
  return all;
}

}  // namespace ile::dist
