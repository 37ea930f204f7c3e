#pragma once
#include "ile/data/progress.h"
#include "ile/descriptors/encoder_descriptor.h"
#include "ile/dist/world.h"
#include "ile/train/encoder_updater.h"

#include <ATen/core/Tensor.h>

#include <cstdint>

namespace torch::optim {
class Optimizer;
}

namespace ile::train {

// Thesis Ch. 8: "all layers are frozen except the last one for 5 epochs with an SGD and a learning rate of
// 0.001. In the second step, all the network layers are finetuned for 25 epochs with an SGD and a learning
// rate of 0.0001." The thesis says only "SGD": momentum and weight decay are ILE's documented choices.
struct FinetuneConfig {
  int head_epochs = 5;
  double head_lr = 1e-3;
  int all_epochs = 25;
  double all_lr = 1e-4;
  int batch_size = 32;
  double momentum = 0.9;
  double weight_decay = 0.0;
  std::uint64_t seed = 0;  // minibatch order (and flips with augment)
  bool augment = false;    // random horizontal flips in phase 2
  // On several ranks, phase 2 normalises with the BatchNorm statistics of the whole minibatch (SyncBatchNorm),
  // as one rank would, so that N ranks run the 1-rank experiment; off, each rank with its slice's.
  bool sync_batchnorm = true;
  // On several ranks, each bucket's gradient all-reduce starts during backward, as soon as its gradients are in
  // (DDP's overlap); the same numbers as reducing after backward, which is kept to measure it (`ile bench dist`).
  bool overlap_gradients = true;
};

// The fewest views a BatchNorm layer normalises over in training, on any number of ranks. Over two views every
// channel of a 1x1 map normalises to +-1 and BatchNorm's backward divides by their tiny spread: one such
// minibatch slice took the gradient norm from about 1e2 to 2e7 and the run to NaN (issue 30). So a last piece of
// an epoch smaller than this joins the minibatch before it, and ranks split a minibatch only when every slice
// gets this many views.
inline constexpr int64_t kMinBatchNormViews = 4;

// A seeded permutation of `count` views for one epoch: the seed and the epoch's index fix it, so every epoch
// differs and reruns agree.
at::Tensor epoch_order(std::uint64_t seed, std::uint64_t epoch, int64_t count);

// Drops every gradient of the optimizer's parameters, as PyTorch's zero_grad(set_to_none=True): the next
// backward then hands each gradient over instead of adding it to zeros. Same numbers, two passes fewer.
void clear_gradients(torch::optim::Optimizer& optimizer);

struct FinetuneTimings {
  double preprocess = 0;  // stored views to one input tensor, once per update
  double features = 0;    // phase 1: the frozen backbone's features, once
  double head = 0;        // phase 1 epochs
  double all = 0;         // phase 2 epochs
  // Of phase 2 on several ranks: the BatchNorm statistics' reductions (SyncBatchNorm), each a small all-reduce
  // whose time is its latency plus the wait for the slowest rank.
  double batch_norm_sync = 0;
  int64_t batch_norm_syncs = 0;
  // Of phase 2 on several ranks: the gradient all-reduce's time after backward, the part that backward did not
  // hide, once per SGD step.
  double gradient_sync = 0;
  int64_t gradient_syncs = 0;
};

// What an update reports while it runs: phase 1's frozen features (views), its head epochs and phase 2
// (views x epochs: done counts every view of every epoch so far).
struct FinetuneProgress {
  data::Progress features;
  data::Progress head;
  data::Progress all;
};

// Two-phase finetuning of an encoder descriptor on the stored views only, data parallel over the ranks of
// `world` (which must outlive it): each rank computes its slice of every minibatch and the gradients are summed.
class TwoPhaseFinetuner : public EncoderUpdater {
 public:
  TwoPhaseFinetuner(descriptors::EncoderDescriptor& descriptor, FinetuneConfig config,
                    dist::World& world = dist::alone());

  // Resizes the head to max(label) + 1 classes, runs both phases, marks the descriptor changed.
  bool update(const std::vector<cv::Mat>& views, const std::vector<int>& labels) override;

  // Phase 1: the backbone stays frozen in eval mode, so its features are computed once and only the head is
  // trained on them (dropout as torchvision places it before the head).
  void train_head(const at::Tensor& inputs, const at::Tensor& targets);
  // Phase 2: every layer in train mode.
  void train_all(const at::Tensor& inputs, const at::Tensor& targets);

  // The minibatches of the next epoch: a seeded permutation cut into batch_size pieces; a last piece of fewer
  // than kMinBatchNormViews views joins the one before.
  std::vector<at::Tensor> epoch_batches(int64_t count);

  const FinetuneTimings& last_timings() const { return timings_; }
  // Epochs trained so far: they seed the next epoch's order, so a resumed run must continue the count.
  std::uint64_t epochs_run() const { return epochs_run_; }
  void set_epochs_run(std::uint64_t epochs) { epochs_run_ = epochs; }
  const FinetuneConfig& config() const { return config_; }
  void set_progress(FinetuneProgress progress) { progress_ = std::move(progress); }

 private:
  descriptors::EncoderDescriptor& descriptor_;
  FinetuneConfig config_;
  dist::World& world_;
  std::uint64_t epochs_run_ = 0;  // seeds each epoch's order, so that every epoch differs yet reruns agree
  FinetuneTimings timings_;
  FinetuneProgress progress_;
};

}  // namespace ile::train
