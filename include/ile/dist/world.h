#pragma once
#include <ATen/core/Tensor.h>

#include <cstdint>
#include <exception>
#include <memory>
#include <string>
#include <utility>
#include <vector>

// A world of ranks that run one experiment together (data parallel), on LibTorch's own distributed stack:
// rendezvous through c10d's TCPStore, collectives through c10d's ProcessGroupGloo. The process has one world,
// as torch.distributed has one default group; a process that joins none is a world of one, where every
// collective is the identity and nothing is sent.
namespace ile::dist {

struct WorldConfig {
  int world_size = 1;
  int rank = 0;
  std::string master_addr = "127.0.0.1";
  int master_port = 29500;
  int timeout_seconds = 120;  // a collective or the rendezvous waiting longer than this fails
  // torchrun's agent store: the launcher serves the store at master_addr:master_port, every rank is its client,
  // each attempt (restart) under its own key prefix.
  bool agent_store = false;
  int attempt = 0;  // TORCHELASTIC_RESTART_COUNT
};

// What a failed c10d or Gloo call says, its first line only: c10::Error appends a LibTorch backtrace, which is
// logged at debug level instead.
std::string error_text(const std::exception& e);

// torchrun's environment contract: WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT, TORCHELASTIC_USE_AGENT_STORE
// ("True") and TORCHELASTIC_RESTART_COUNT, each where set, over `defaults`. A value that is not a number in range
// throws std::invalid_argument naming the variable.
WorldConfig from_environment(WorldConfig defaults);

// A port of 127.0.0.1 that nobody listens on now (the kernel's pick for port 0), as torchrun --standalone picks
// its rendezvous port. Throws std::runtime_error when no socket can be bound.
int free_port();

// Rows [begin, end) of `count` that `rank` of `size` takes: contiguous, the first count % size ranks one more.
std::pair<int64_t, int64_t> shard(int64_t count, int rank, int size);

// A collective that was started and is not yet waited for.
class PendingCollective {
 public:
  virtual ~PendingCollective() = default;
  // Blocks until the collective is done; throws as the blocking collective would.
  virtual void wait() = 0;
};

class World {
 public:
  virtual ~World() = default;
  virtual int rank() const = 0;
  virtual int size() const = 0;
  bool is_root() const { return rank() == 0; }
  const WorldConfig& config() const { return config_; }

  // Collectives, in place, named by `what` in the error a failed or timed-out peer raises, which also names the
  // peers whose heartbeat stopped ("dist: all_reduce of gradients failed on rank 0 of 2: rank 1 stopped ...").
  // Every rank must call the same ones in order.
  virtual void all_reduce_sum(std::vector<at::Tensor>& tensors, const std::string& what) = 0;
  // all_reduce_sum of one contiguous tensor, started: a large one goes on in the world's communication thread
  // while the caller computes, a small one (the direct exchange) is done before this returns; either is done (in
  // place) when wait() returns. Every rank must start the same ones in order.
  virtual std::unique_ptr<PendingCollective> start_all_reduce_sum(at::Tensor flat, const std::string& what) = 0;
  virtual void all_reduce_max(at::Tensor& tensor, const std::string& what) = 0;
  virtual void broadcast_from_root(std::vector<at::Tensor>& tensors, const std::string& what) = 0;
  // Every rank's `part` stacked along dim 0 in rank order; `rows[r]` is how many rows rank r gives.
  virtual at::Tensor all_gather_rows(const at::Tensor& part, const std::vector<int64_t>& rows,
                                     const std::string& what) = 0;
  // Each rank's `text` (rank order), exchanged through the store.
  virtual std::vector<std::string> all_gather_text(const std::string& key, const std::string& text) = 0;
  // How often `rank` has beaten so far: in a world of several, every rank's process beats once a second from a
  // thread of its own, so a count that stops moving belongs to a rank that died or was stopped (a world of one
  // returns 0). Throws std::runtime_error when rank 0's store does not answer.
  virtual int64_t heartbeats(int rank) const = 0;

 protected:
  explicit World(WorldConfig config) : config_(std::move(config)) {}
  WorldConfig config_;
};

// A world of one rank, for what runs without peers (a library caller, a test).
World& alone();

// Connects to the world `config` describes (a world of one needs no peers): every rank waits for the others at
// master_addr:master_port, rank 0 serving the store, for at most config.timeout_seconds. Throws
// std::runtime_error naming the rank and the address on failure.
std::unique_ptr<World> connect(const WorldConfig& config);

// Every rank's `part`, rows shard(count, r, size) of a whole of `count` rows, stacked back into that whole.
at::Tensor all_gather_shards(World& world, const at::Tensor& part, int64_t count, const std::string& what);

// The gradient sum of a minibatch split over ranks, computed as PyTorch's DDP reducer does: each rank runs
// backward of (its slice's mean loss x its share of the minibatch), and the gradients are summed over ranks in
// buckets of parameters taken in reverse order (about the order backward produces them), the first of about
// 1 MiB, the others of about kGradientBucketBytes. With `overlap`, a gradient hook copies each gradient into its
// bucket as it arrives and starts the bucket's all-reduce once it is full, buckets in order on every rank, while
// backward computes the rest; without, the same buckets are reduced after backward: the same numbers either way,
// for one backward per finish() with the gradients cleared before it (as train_all does; a second gradient of a
// bucket already started throws std::logic_error). A parameter that gets no gradient counts as zeros; with
// overlap it must get none on every rank, or the ranks start that bucket at different times. The parameters must
// outlive the reducer.
class GradientReducer {
 public:
  static constexpr int64_t kFirstBucketBytes = 1 << 20;
  static constexpr int64_t kGradientBucketBytes = 4 << 20;

  GradientReducer(World& world, const std::vector<at::Tensor>& parameters, bool overlap);
  ~GradientReducer();  // removes the hooks
  GradientReducer(const GradientReducer&) = delete;
  GradientReducer& operator=(const GradientReducer&) = delete;

  // After backward: starts the buckets still waiting, waits for all, and writes the sums into the gradients.
  // Returns the seconds it took: the communication that backward did not hide.
  double finish();
  std::size_t buckets() const { return buckets_.size(); }
  // Buckets whose all-reduce started during the backward before the last finish() (0 without overlap).
  std::size_t started_during_backward() const { return last_started_during_backward_; }

 private:
  struct Bucket {
    std::vector<at::Tensor> parameters;
    std::vector<int64_t> offsets;  // of each parameter's gradient in `flat`
    at::Tensor flat;
    std::vector<bool> has;  // which gradients are in `flat` this step
    std::size_t arrived = 0;
    std::unique_ptr<PendingCollective> pending;
  };
  static at::Tensor slice(const Bucket& bucket, std::size_t index);  // its gradient's place in `flat`
  void arrive(std::size_t bucket, std::size_t index, const at::Tensor& gradient);
  void start(Bucket& bucket);

  World& world_;
  std::vector<Bucket> buckets_;
  std::size_t next_ = 0;  // the next bucket to start: in order, so that every rank starts the same sequence
  std::size_t started_during_backward_ = 0, last_started_during_backward_ = 0;
  std::vector<std::pair<at::Tensor, unsigned>> hooks_;
};

}  // namespace ile::dist
