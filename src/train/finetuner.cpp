#include "ile/train/finetuner.h"

#include "ile/data/clock.h"
#include "ile/dist/world.h"
#include "ile/encoders/preprocess.h"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <functional>
#include <stdexcept>

namespace ile::train {

namespace {

torch::optim::SGD make_sgd(std::vector<at::Tensor> parameters, double lr, const FinetuneConfig& config) {
  return torch::optim::SGD(std::move(parameters),
                           torch::optim::SGDOptions(lr).momentum(config.momentum).weight_decay(config.weight_decay));
}

// Phase 2 on several ranks of `world` uses SyncBatchNorm while it lives, when `on` (train.sync_batchnorm), and
// counts the time its reductions take (their latency and the wait for slower ranks) into `timings`.
class BatchNormSync {
 public:
  BatchNormSync(encoders::EncoderImpl& encoder, dist::World& world, bool on, FinetuneTimings& timings)
      : encoder_(encoder), reducer_([&world, &timings](at::Tensor& statistics) {
          const auto start = std::chrono::steady_clock::now();
          std::vector<at::Tensor> tensors{statistics};
          world.all_reduce_sum(tensors, "BatchNorm statistics");
          timings.batch_norm_sync += seconds_since(start);
          ++timings.batch_norm_syncs;
        }) {
    if (world.size() > 1 && on) encoder_.set_batch_norm_reducer(&reducer_);
  }
  ~BatchNormSync() { encoder_.set_batch_norm_reducer(nullptr); }
  BatchNormSync(const BatchNormSync&) = delete;
  BatchNormSync& operator=(const BatchNormSync&) = delete;

 private:
  encoders::EncoderImpl& encoder_;
  encoders::StatisticsReducer reducer_;
};

// The views of a global minibatch of `count` that this rank computes, and the share of the minibatch's mean
// loss they carry. A minibatch too small to give every rank kMinBatchNormViews views is computed whole by every
// rank, each with a 1/size share: the summed gradient and (with SyncBatchNorm) the statistics are then the same.
struct Slice {
  int64_t begin, end;
  double share;
};

Slice rank_slice(int64_t count, const dist::World& world) {
  if (world.size() == 1) return {0, count, 1.0};
  if (count < kMinBatchNormViews * world.size()) return {0, count, 1.0 / world.size()};
  const auto [begin, end] = dist::shard(count, world.rank(), world.size());
  return {begin, end, static_cast<double>(end - begin) / static_cast<double>(count)};
}

// Where training stands, for the error that a non-finite value raises.
std::string position(const std::string& phase, int epoch, int epochs, std::size_t minibatch, std::size_t minibatches) {
  return phase + ", epoch " + std::to_string(epoch + 1) + " of " + std::to_string(epochs) + ", minibatch " +
         std::to_string(minibatch + 1) + " of " + std::to_string(minibatches);
}

// Whether every one of `tensors` (their gradients with `gradients`) is finite, in one summed check: finite
// values almost never sum to an infinity, and where they do first_non_finite looks at each.
bool all_finite(const std::vector<at::Tensor>& tensors, bool gradients) {
  std::vector<at::Tensor> sums;
  for (const at::Tensor& value : tensors) {
    const at::Tensor& tensor = gradients ? value.grad() : value;
    if (tensor.defined() && tensor.is_floating_point()) sums.push_back(tensor.sum());
  }
  return sums.empty() || torch::stack(sums).sum().isfinite().item<bool>();
}

// The name of the first of `named` that holds a NaN or an infinity (of its gradient with `gradients`), or "".
std::string first_non_finite(const torch::OrderedDict<std::string, at::Tensor>& named, bool gradients) {
  if (all_finite(named.values(), gradients)) return "";
  for (const auto& item : named) {
    const at::Tensor& tensor = gradients ? item.value().grad() : item.value();
    if (tensor.defined() && tensor.is_floating_point() && !tensor.isfinite().all().item<bool>()) return item.key();
  }
  return "";
}

// Throws std::runtime_error when the loss or a gradient of `module` is not finite, naming where() and the layer.
// Names are looked up, and where() is built, only then: this runs after every minibatch.
void require_finite_step(torch::nn::Module& module, const at::Tensor& loss, const std::function<std::string()>& where) {
  if (loss.isfinite().item<bool>() && all_finite(module.parameters(), true)) return;
  if (!loss.isfinite().item<bool>()) {
    std::string layer = first_non_finite(module.named_parameters(), false);
    if (layer.empty()) layer = first_non_finite(module.named_buffers(), false);
    throw std::runtime_error(where() + ": the loss is not finite (" +
                             (layer.empty() ? std::string("every parameter and buffer is finite, so an activation "
                                                          "overflowed")
                                            : layer + " is not finite") +
                             ")");
  }
  if (const std::string layer = first_non_finite(module.named_parameters(), true); !layer.empty())
    throw std::runtime_error(where() + ": the gradient of " + layer + " is not finite");
}

std::vector<at::Tensor> parameters_and_buffers(torch::nn::Module& module) {
  std::vector<at::Tensor> tensors = module.parameters();
  for (const at::Tensor& buffer : module.buffers()) tensors.push_back(buffer);
  return tensors;
}

}  // namespace

at::Tensor epoch_order(std::uint64_t seed, std::uint64_t epoch, int64_t count) {
  at::Generator generator = at::detail::createCPUGenerator(seed * 1000003 + epoch);
  return torch::randperm(count, generator, torch::kLong);
}

void clear_gradients(torch::optim::Optimizer& optimizer) {
  for (auto& group : optimizer.param_groups())
    for (auto& parameter : group.params()) parameter.mutable_grad().reset();
}

TwoPhaseFinetuner::TwoPhaseFinetuner(descriptors::EncoderDescriptor& descriptor, FinetuneConfig config,
                                     dist::World& world)
    : descriptor_(descriptor), config_(config), world_(world) {
  if (config_.batch_size < kMinBatchNormViews)
    throw std::invalid_argument("train.batch_size must be at least " + std::to_string(kMinBatchNormViews) +
                                " (BatchNorm)");
  if (config_.head_epochs < 0 || config_.all_epochs < 0) throw std::invalid_argument("epochs must be >= 0");
}

std::vector<at::Tensor> TwoPhaseFinetuner::epoch_batches(int64_t count) {
  const at::Tensor order = epoch_order(config_.seed, epochs_run_++, count);
  std::vector<at::Tensor> batches;
  for (int64_t start = 0; start < count; start += config_.batch_size) {
    const int64_t end = std::min<int64_t>(count, start + config_.batch_size);
    if (end - start < kMinBatchNormViews && !batches.empty())
      batches.back() = order.slice(0, start - batches.back().size(0), end);
    else
      batches.push_back(order.slice(0, start, end));
  }
  return batches;
}

void TwoPhaseFinetuner::train_head(const at::Tensor& inputs, const at::Tensor& targets) {
  encoders::EncoderImpl& encoder = descriptor_.encoder();
  auto start = std::chrono::steady_clock::now();
  encoder.eval();
  at::Tensor features;
  {
    torch::NoGradGuard no_grad;
    // Each rank computes its shard of the views; all gather the rest.
    dist::World& world = world_;
    const auto [begin, end] = dist::shard(inputs.size(0), world.rank(), world.size());
    std::vector<at::Tensor> parts{torch::empty({0, encoder.head()->options.in_features()})};
    const auto views = static_cast<std::size_t>(end - begin);
    if (progress_.features) progress_.features(0, views);
    for (int64_t first = begin; first < end; first += config_.batch_size) {
      parts.push_back(encoder.head_input(inputs.slice(0, first, std::min(end, first + config_.batch_size))));
      if (progress_.features) progress_.features(std::min<std::size_t>(views, first - begin + config_.batch_size), views);
    }
    features = torch::cat(parts);
    if (world.size() > 1) features = dist::all_gather_shards(world, features, inputs.size(0), "phase-1 features");
  }
  timings_.features += seconds_since(start);

  start = std::chrono::steady_clock::now();
  torch::nn::Linear& head = encoder.head();
  head->train();
  torch::optim::SGD optimizer = make_sgd(head->parameters(), config_.head_lr, config_);
  const std::size_t head_total = static_cast<std::size_t>(inputs.size(0)) * config_.head_epochs;
  std::size_t head_done = 0;
  if (progress_.head) progress_.head(0, head_total);
  for (int epoch = 0; epoch < config_.head_epochs; ++epoch) {
    const std::vector<at::Tensor> batches = epoch_batches(inputs.size(0));
    for (std::size_t b = 0; b < batches.size(); ++b) {
      const at::Tensor& batch = batches[b];
      clear_gradients(optimizer);
      const at::Tensor input = encoders::dropout(features.index_select(0, batch), encoder.head_dropout(), encoder.generator());
      const at::Tensor loss = torch::nn::functional::cross_entropy(head(input), targets.index_select(0, batch));
      loss.backward();
      require_finite_step(*head, loss, [&] { return position("phase 1 (head)", epoch, config_.head_epochs, b, batches.size()); });
      optimizer.step();
      head_done += static_cast<std::size_t>(batch.size(0));
    }
    if (progress_.head) progress_.head(head_done, head_total);
  }
  encoder.eval();
  timings_.head += seconds_since(start);
}

void TwoPhaseFinetuner::train_all(const at::Tensor& inputs, const at::Tensor& targets) {
  encoders::EncoderImpl& encoder = descriptor_.encoder();
  const auto start = std::chrono::steady_clock::now();
  encoder.train();
  dist::World& world = world_;
  const BatchNormSync batch_norm_sync(encoder, world, config_.sync_batchnorm, timings_);
  dist::GradientReducer gradients(world, encoder.parameters(), config_.overlap_gradients);
  torch::optim::SGD optimizer = make_sgd(encoder.parameters(), config_.all_lr, config_);
  const std::size_t total = static_cast<std::size_t>(inputs.size(0)) * config_.all_epochs;
  std::size_t done = 0;
  if (progress_.all) progress_.all(0, total);
  for (int epoch = 0; epoch < config_.all_epochs; ++epoch) {
    const std::vector<at::Tensor> minibatches = epoch_batches(inputs.size(0));
    for (std::size_t b = 0; b < minibatches.size(); ++b) {
      const at::Tensor& minibatch = minibatches[b];
      // Every rank draws the whole minibatch's flips, so that the random stream stays the same on all.
      const at::Tensor flip = config_.augment ? torch::rand({minibatch.size(0)}, encoder.generator()) < 0.5 : at::Tensor();
      const Slice slice = rank_slice(minibatch.size(0), world);
      const at::Tensor batch = minibatch.slice(0, slice.begin, slice.end);
      at::Tensor input = inputs.index_select(0, batch);
      if (config_.augment) {
        input = torch::where(flip.slice(0, slice.begin, slice.end).view({-1, 1, 1, 1}), input.flip({3}), input);
      }
      if (descriptor_.config().channels_last) input = input.contiguous(at::MemoryFormat::ChannelsLast);
      if (world.size() > 1) encoder.set_minibatch_slice({minibatch.size(0), slice.begin, slice.end});
      clear_gradients(optimizer);
      at::Tensor loss = torch::nn::functional::cross_entropy(encoder.forward(input), targets.index_select(0, batch));
      if (world.size() > 1) loss = loss * slice.share;
      loss.backward();
      if (world.size() > 1) {
        timings_.gradient_sync += gradients.finish();
        ++timings_.gradient_syncs;
      }
      require_finite_step(encoder, loss, [&] {
        return position("phase 2 (all layers)", epoch, config_.all_epochs, b, minibatches.size());
      });
      optimizer.step();
      done += static_cast<std::size_t>(minibatch.size(0));
      if (progress_.all) progress_.all(done, total);
    }
  }
  encoder.set_minibatch_slice({});
  // Without SyncBatchNorm each rank's running statistics saw only its slices: rank 0's are kept by all.
  if (world.size() > 1 && !config_.sync_batchnorm) {
    std::vector<at::Tensor> buffers = encoder.buffers();
    world.broadcast_from_root(buffers, "BatchNorm running statistics");
  }
  if (const std::string layer = first_non_finite(encoder.named_buffers(), false); !layer.empty())
    throw std::runtime_error("after phase 2 (all layers): " + layer + " is not finite");
  encoder.eval();
  timings_.all += seconds_since(start);
}

bool TwoPhaseFinetuner::update(const std::vector<cv::Mat>& views, const std::vector<int>& labels) {
  if (views.size() != labels.size()) throw std::invalid_argument("finetune: views and labels differ in count");
  if (views.size() < 2) return false;  // BatchNorm needs two views; nothing to learn from one
  timings_ = {};
  auto start = std::chrono::steady_clock::now();
  const at::Tensor inputs =
      encoders::to_input_batch(views, descriptor_.config().input_size, descriptor_.config().channels_last);
  const at::Tensor targets = torch::tensor(std::vector<int64_t>(labels.begin(), labels.end()), torch::kLong);
  timings_.preprocess = seconds_since(start);
  descriptor_.encoder().set_num_classes(*std::max_element(labels.begin(), labels.end()) + 1);
  if (world_.size() > 1) {  // every rank starts from rank 0's network, so that all take the same steps
    std::vector<at::Tensor> state = parameters_and_buffers(descriptor_.encoder());
    torch::NoGradGuard no_grad;
    world_.broadcast_from_root(state, "the network before finetuning");
  }
  train_head(inputs, targets);
  train_all(inputs, targets);
  descriptor_.mark_changed();
  return true;
}

}  // namespace ile::train
