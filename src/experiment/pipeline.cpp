#include "ile/experiment/pipeline.h"

#include "ile/data/image_pack.h"
#include "ile/data/manifest.h"
#include "ile/data/mhri.h"
#include "ile/descriptors/encoder_descriptor.h"
#include "ile/descriptors/factory.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <fstream>
#include <limits>
#include <set>

namespace ile::experiment {

namespace {

std::shared_ptr<const data::ImagePack> open_pack(const DataSpec& d) {
  if (d.pack.empty()) return nullptr;
  auto pack = std::make_shared<const data::ImagePack>(d.pack);
  spdlog::info("reading images from pack {} ({} images)", d.pack.string(), pack->size());
  return pack;
}

data::Stream manifest_source(const DataSpec& d) {
  if (d.manifest.empty()) throw SpecError("data.manifest", "is required when data.source = manifest");
  return data::manifest_stream(d.manifest, open_pack(d));
}

void require_root(const DataSpec& d) {
  if (d.core50.root.empty() && d.pack.empty())
    throw SpecError("data.root", "is required when data.source = " + d.source + " (or data.pack)");
}

// The offline variants see every training sample as one batch.
std::unique_ptr<data::Stream> all_at_once(const data::Stream& stream) {
  auto offline = std::make_unique<data::Stream>(stream);
  offline->train_batches.assign(1, {});
  for (const data::Batch& batch : stream.train_batches)
    offline->train_batches[0].insert(offline->train_batches[0].end(), batch.begin(), batch.end());
  return offline;
}

}  // namespace

data::Stream load_stream(const ExperimentSpec& spec) {
  const DataSpec& d = spec.data;
  if (d.source == "manifest") return manifest_source(d);
  if (d.source == "core50") {
    require_root(d);
    if (d.core50.filelists.empty()) throw SpecError("data.filelists", "is required when data.source = core50");
    data::Core50Config core50 = d.core50;
    core50.run = d.runs.front();  // a repetition's one run
    core50.pack = open_pack(d);
    std::size_t skipped = 0;
    data::Stream stream = data::core50_stream(core50, &skipped);
    if (skipped > 0) spdlog::warn("data.allow_missing: skipped {} listed images that do not exist", skipped);
    return stream;
  }
  if (d.source == "mhri")
    throw SpecError("data.source",
                    "mhri is a leave-one-user-out protocol of folds (leave_one_out_plan), not one stream");
  return data::fashion_mnist_stream(d.fashion);
}

std::vector<data::Stream> load_folds(const ExperimentSpec& spec) {
  const DataSpec& d = spec.data;
  if (d.source == "mhri") {
    require_root(d);
    return data::leave_one_group_out(data::mhri_tree(d.core50.root, open_pack(d)));
  }
  if (d.source == "manifest") return data::leave_one_group_out(data::pool_by_group(manifest_source(d)));
  throw SpecError("data.source", "leave-one-user-out needs mhri or a manifest with a group column, not " + d.source);
}

eval::TestSchedule test_schedule(const ExperimentSpec& spec) {
  return {spec.data.test_subsample, spec.data.full_test_at_end};
}

Pipeline build_pipeline(const ExperimentSpec& spec, const data::Stream& stream, dist::World& world) {
  const Variant& v = spec.variant;
  Pipeline p;
  if (v.offline()) p.rebatched = all_at_once(stream);
  p.stream = v.offline() ? p.rebatched.get() : &stream;

  descriptors::DescriptorConfig descriptor = spec.descriptor;
  descriptor.encoder.seed = spec.seed;
  p.descriptor = descriptors::make_descriptor(descriptor);
  auto* encoder = dynamic_cast<descriptors::EncoderDescriptor*>(p.descriptor.get());
  if (v.retrains && encoder == nullptr)
    throw SpecError("learner.variant", v.name() + " retrains the encoder: descriptor.kind must be a CNN");

  p.finetune = spec.train.finetune;
  if (v.offline()) {  // one phase over all data
    p.finetune.head_epochs = 0;
    p.finetune.all_epochs = spec.train.offline_epochs;
    p.finetune.all_lr = spec.train.offline_lr;
  }
  if (v.retrains) p.updater = std::make_unique<train::TwoPhaseFinetuner>(*encoder, p.finetune, world);

  p.memory.cap = v.capped_memory ? spec.memory.cap : 0;
  p.memory.policy = spec.memory.policy;
  p.memory.metric = spec.memory.metric;
  p.memory.k = spec.memory.k;
  p.memory.n_updates = spec.memory.n_updates;
  if (spec.memory.unknown_distance > 0) p.memory.unknown_distance = static_cast<float>(spec.memory.unknown_distance);
  p.memory.seed = spec.seed;
  if (v.softmax()) {
    p.softmax = std::make_unique<train::SoftmaxRegression>(spec.train.finetune);
    p.learner = std::make_unique<learner::Learner>(*p.descriptor, *p.softmax, world);
  } else {
    p.learner = std::make_unique<learner::Learner>(*p.descriptor, p.memory, p.updater.get(), v.retrains_on, world);
  }
  return p;
}

double network_mb(const Pipeline& pipeline) {
  int64_t parameters = pipeline.softmax ? pipeline.softmax->parameter_count() : 0;
  if (auto* encoder = dynamic_cast<descriptors::EncoderDescriptor*>(pipeline.descriptor.get()))
    for (const at::Tensor& p : encoder->encoder().parameters()) parameters += p.numel();
  return static_cast<double>(parameters) * sizeof(float) / 1e6;
}

namespace {

double available_memory_bytes() {
  std::ifstream meminfo("/proc/meminfo");
  std::string name;
  double kilobytes = 0;
  std::string unit;
  while (meminfo >> name >> kilobytes >> unit)
    if (name == "MemAvailable:") return kilobytes * 1024;
  return std::numeric_limits<double>::infinity();  // unknown: nothing is refused
}

constexpr double kMemoryShare = 0.9;

std::string bytes_text(double bytes) {
  return bytes < 1e9 ? fmt::format("{:.1f} MB", bytes / 1e6) : fmt::format("{:.2f} GB", bytes / 1e9);
}

}  // namespace

std::string MemoryEstimate::summary() const {
  return fmt::format("about {} (descriptors {} at {} floats a view, stored views {}, finetuning input {}) of {} "
                     "available",
                     bytes_text(total_bytes()), bytes_text(descriptors_bytes), descriptor_floats,
                     bytes_text(views_bytes), bytes_text(finetune_bytes), bytes_text(available_bytes));
}

MemoryEstimate estimate_memory(Pipeline& p, const ExperimentSpec& spec) {
  MemoryEstimate estimate;
  estimate.available_bytes = available_memory_bytes();
  const data::Stream& stream = *p.stream;
  std::size_t train = 0, largest_batch = 0;
  for (const data::Batch& batch : stream.train_batches) {
    train += batch.size();
    largest_batch = std::max(largest_batch, batch.size());
  }
  if (train == 0) return estimate;
  const cv::Mat view = data::load_image(stream.train_batches.front().front());
  estimate.descriptor_floats = p.descriptor->describe({view}).cols();
  std::set<int> labels;
  for (const data::Batch& batch : stream.train_batches)
    for (const data::Sample& sample : batch) labels.insert(sample.label);
  // The memory keeps at most cap clusters a label (+d), each with its view; the softmax baseline keeps none.
  std::size_t kept = p.softmax ? 0 : train;
  if (p.memory.cap > 0) kept = std::min(kept, p.memory.cap * labels.size());
  // Describing n views holds their rows twice for a moment (a chunk of at most kDescribeChunk, and the whole), while
  // the memory keeps its own: the peak is the memory plus the larger of a batch and the test set, so described.
  const auto describing = [](std::size_t n) { return n + std::min(n, learner::kDescribeChunk); };
  const double descriptor_bytes = static_cast<double>(estimate.descriptor_floats) * sizeof(float);
  estimate.descriptors_bytes =
      descriptor_bytes * static_cast<double>(kept + std::max(describing(largest_batch), describing(stream.test.size())));
  estimate.views_bytes = static_cast<double>(view.total() * view.elemSize()) * static_cast<double>(kept);
  if (p.updater) {
    const double side = spec.descriptor.encoder.input_size;
    estimate.finetune_bytes = 3 * side * side * sizeof(float) * static_cast<double>(kept);
  }
  // A margin for what the estimate leaves out: the network's activations, the descriptors' own buffers.
  if (estimate.total_bytes() > kMemoryShare * estimate.available_bytes)
    throw SpecError("descriptor.size",
                    "the run would need " + estimate.summary() +
                        ", more than " + std::to_string(static_cast<int>(100 * kMemoryShare)) +
                        " % of it: lower descriptor.size (now " + std::to_string(spec.descriptor.size) +
                        "), encoder.input_size, data.train_per_class / data.test_per_class or memory.cap");
  return estimate;
}

}  // namespace ile::experiment
