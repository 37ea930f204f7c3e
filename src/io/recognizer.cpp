#include "ile/io/recognizer.h"

#include "hdf5_file.h"
#include "ile/data/label.h"
#include "ile/io/atomic_file.h"
#include "ile/io/bundle.h"
#include "ile/learner/learner.h"

#include "ile/descriptors/encoder_descriptor.h"
#include "ile/io/checkpoint.h"

#include <algorithm>
#include <cstring>
#include <fstream>
#include <map>
#include <optional>
#include <stdexcept>

#include <spdlog/spdlog.h>

namespace ile {
namespace {

namespace fs = std::filesystem;

}  // namespace

struct Recognizer::State {
  fs::path bundle;
  nlohmann::json manifest;
  std::vector<std::string> labels;
  std::unique_ptr<memory::ClusterMemory> memory;
  std::uint64_t next_view_id = 0;
  // The descriptor the run learned with: a static one, or the C++ encoder holding the bundle's tensors.
  std::unique_ptr<descriptors::Descriptor> descriptor;

  descriptors::Matrix describe(const std::vector<cv::Mat>& images) { return descriptor->describe(images); }
};

Recognizer::Recognizer(std::unique_ptr<State> state) : state_(std::move(state)) {}
Recognizer::Recognizer(Recognizer&&) noexcept = default;
Recognizer& Recognizer::operator=(Recognizer&&) noexcept = default;
Recognizer::~Recognizer() = default;

Recognizer Recognizer::open(const fs::path& bundle, const RecognizerOptions& options) {
  const int threads = runtime::configure_threads(options.threads);
  auto state = std::make_unique<State>();
  state->bundle = bundle;
  state->manifest = io::read_bundle_manifest(bundle);
  const nlohmann::json& manifest = state->manifest;
  std::map<std::string, fs::path> files;  // by role, each checked against its recorded size and SHA-256
  for (const auto& file : manifest.at("files").items())
    files[file.key()] = io::verified_bundle_file(bundle, manifest, file.key());
  const fs::path& memory_file = files.at("memory");

  const io::hdf5::Reader in(memory_file);
  if (!in.has_attribute("/", "format") || in.string_attribute("/", "format") != std::string(io::kBundleFormat) + "-memory")
    throw std::runtime_error(memory_file.string() + ": not an ILE bundle memory");
  if (in.int_attribute("/", "version") != io::kBundleVersion)
    throw std::runtime_error(memory_file.string() + ": bundle memory of another format version");
  try {
    state->labels = nlohmann::json::parse(in.text("/labels.json")).get<std::vector<std::string>>();
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error(memory_file.string() + ": /labels.json is not a JSON list of names: " + e.what());
  }

  const nlohmann::json& m = manifest.at("memory");
  memory::MemoryConfig config;
  config.metric = memory::parse_metric(m.at("metric"));
  config.k = m.at("k");
  config.cap = m.at("cap");
  config.policy = memory::parse_policy(m.at("policy"));
  config.n_updates = m.at("n_updates");
  if (m.at("unknown_distance").get<float>() > 0) config.unknown_distance = m.at("unknown_distance").get<float>();
  config.seed = m.at("seed");
  state->memory = std::make_unique<memory::ClusterMemory>(config);
  try {
    state->memory->restore(io::hdf5::read_memory_state(in, "/memory"));
  } catch (const std::invalid_argument& e) {  // a consistent file whose state breaks the manifest's settings
    throw std::runtime_error(memory_file.string() + ": its memory does not fit the manifest's: " + e.what());
  }
  for (const memory::Cluster& cluster : state->memory->clusters())
    state->next_view_id = std::max(state->next_view_id, cluster.view_id + 1);

  const nlohmann::json& d = manifest.at("descriptor");
  descriptors::DescriptorConfig descriptor;
  descriptor.kind = d.at("kind");
  descriptor.size = d.at("size");
  if (files.count("vocabulary") > 0) descriptor.vocabulary = files.at("vocabulary");
  if (d.contains("encoder")) {
    const nlohmann::json& e = d.at("encoder");
    descriptor.encoder.input_size = e.at("input_size");
    descriptor.encoder.normalize = e.at("normalize");
    descriptor.encoder.gap512 = e.at("gap512");
    descriptor.encoder.channels_last = e.at("channels_last");
    descriptor.encoder.optimize_inference = e.at("optimize_inference");
  }
  state->descriptor = descriptors::make_descriptor(descriptor);
  if (auto* encoder = dynamic_cast<descriptors::EncoderDescriptor*>(state->descriptor.get())) {
    const fs::path& encoder_file = files.at("encoder");
    const io::hdf5::Reader tensors(encoder_file);
    if (!tensors.has_attribute("/", "format") ||
        tensors.string_attribute("/", "format") != std::string(io::kBundleFormat) + "-encoder")
      throw std::runtime_error(encoder_file.string() + ": not an ILE bundle encoder");
    if (tensors.int_attribute("/", "version") != io::kBundleVersion)
      throw std::runtime_error(encoder_file.string() + ": bundle encoder of another format version");
    const auto [arch, named] = io::hdf5::read_encoder_tensors(tensors, "/encoder");
    if (arch != encoder->encoder().arch())
      throw std::runtime_error(encoder_file.string() + ": holds a " + arch + ", the manifest says " +
                               encoder->encoder().arch());
    try {
      io::restore_encoder(*encoder, named);
    } catch (const std::invalid_argument& e) {
      throw std::runtime_error(encoder_file.string() + ": " + e.what());
    }
  }
  spdlog::info("bundle {}: {} labels, {} clusters, {}", bundle.string(), state->labels.size(),
               state->memory->size(), runtime::threads_summary(threads));
  return Recognizer(std::move(state));
}

std::vector<Recognition> Recognizer::classify(const std::vector<cv::Mat>& images) {
  std::vector<Recognition> results;
  if (images.empty()) return results;
  runtime::adapt_threads();
  const descriptors::Matrix described = state_->describe(images);
  learner::require_memory_width(*state_->memory, described, "the image(s)");
  for (const memory::Prediction& p : state_->memory->predict(described)) {
    Recognition r;
    r.unknown = p.unknown();
    r.label_id = p.label;
    r.label = r.unknown ? data::kUnknownLabel
              : p.label < static_cast<int>(state_->labels.size()) ? state_->labels[p.label]
                                                                   : "label " + std::to_string(p.label);
    r.confidence = p.confidence;
    r.distance = p.distance;
    results.push_back(r);
  }
  return results;
}

Recognition Recognizer::classify(const cv::Mat& image) { return classify(std::vector<cv::Mat>{image}).front(); }

void Recognizer::teach(const cv::Mat& image, const std::string& label) {
  data::check_label(label);
  auto known = std::find(state_->labels.begin(), state_->labels.end(), label);
  const int id = static_cast<int>(known - state_->labels.begin());
  if (known == state_->labels.end()) state_->labels.push_back(label);
  runtime::adapt_threads();
  const descriptors::Matrix described = state_->describe({image});
  learner::require_memory_width(*state_->memory, described, "the image");
  state_->memory->insert(described.row(0), id, state_->next_view_id++);
}

void Recognizer::save() const {
  io::write_bundle_memory(state_->bundle, state_->manifest, state_->memory->state(), state_->labels);
}

const std::vector<std::string>& Recognizer::labels() const { return state_->labels; }
const fs::path& Recognizer::bundle() const { return state_->bundle; }

}  // namespace ile
