#include "ile/experiment/pipeline.h"

#include "ile/data/image_pack.h"
#include "ile/data/manifest.h"
#include "ile/data/mhri.h"
#include "ile/descriptors/encoder_descriptor.h"
#include "ile/descriptors/factory.h"

#include <spdlog/spdlog.h>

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
    throw SpecError("data.source", "mhri is the leave-one-user-out protocol: run it with `ile bench mhri`");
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

Pipeline build_pipeline(const ExperimentSpec& spec, const data::Stream& stream) {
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
  if (v.retrains) p.updater = std::make_unique<train::TwoPhaseFinetuner>(*encoder, p.finetune);

  p.memory.cap = v.capped_memory ? spec.memory.cap : 0;
  p.memory.policy = spec.memory.policy;
  p.memory.metric = spec.memory.metric;
  p.memory.k = spec.memory.k;
  p.memory.n_updates = spec.memory.n_updates;
  if (spec.memory.unknown_distance > 0) p.memory.unknown_distance = static_cast<float>(spec.memory.unknown_distance);
  p.memory.seed = spec.seed;
  if (v.softmax()) {
    p.softmax = std::make_unique<train::SoftmaxRegression>(spec.train.finetune);
    p.learner = std::make_unique<learner::Learner>(*p.descriptor, *p.softmax);
  } else {
    p.learner = std::make_unique<learner::Learner>(*p.descriptor, p.memory, p.updater.get(), v.retrains_on);
  }
  return p;
}

double network_mb(const Pipeline& pipeline) {
  int64_t parameters = pipeline.softmax ? pipeline.softmax->parameter_count() : 0;
  if (auto* encoder = dynamic_cast<descriptors::EncoderDescriptor*>(pipeline.descriptor.get()))
    for (const at::Tensor& p : encoder->encoder().parameters()) parameters += p.numel();
  return static_cast<double>(parameters) * sizeof(float) / 1e6;
}

}  // namespace ile::experiment
