#include "ile/io/recognizer.h"

#include "hdf5_file.h"
#include "ile/data/label.h"
#include "ile/io/atomic_file.h"
#include "ile/io/bundle.h"
#include "ile/learner/learner.h"

#include "ile/descriptors/encoder_descriptor.h"
#include "ile/io/checkpoint.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <optional>
#include <stdexcept>

#include <opencv2/imgproc.hpp>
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

  // The channels the memory's descriptors were made from (1 or 3), for descriptors whose width follows them
  // (raw, hc_rgb, hog); 0 when either fits (the CNNs), -1 until known. A camera's colour frame is then described
  // as the gray views a bundle learned, and the other way round, instead of failing on the width.
  int channels = -1;

  descriptors::Matrix describe(const std::vector<cv::Mat>& images) {
    if (channels < 0 && memory->size() > 0) channels = memory_channels();
    if (channels <= 0) return descriptor->describe(images);
    std::vector<cv::Mat> conformed;
    for (const cv::Mat& image : images) {
      if (image.channels() == channels || (image.channels() != 1 && image.channels() != 3)) {
        conformed.push_back(image);
      } else {
        conformed.emplace_back();
        cv::cvtColor(image, conformed.back(), channels == 1 ? cv::COLOR_BGR2GRAY : cv::COLOR_GRAY2BGR);
      }
    }
    return descriptor->describe(conformed);
  }
  int memory_channels() const {
    if (dynamic_cast<const descriptors::EncoderDescriptor*>(descriptor.get()) != nullptr) return 0;
    const auto width = [&](int type) {
      return static_cast<std::size_t>(descriptor->describe({cv::Mat(32, 32, type, cv::Scalar::all(128))}).cols());
    };
    const std::size_t gray = width(CV_8UC1), colour = width(CV_8UC3);
    if (gray == colour) return 0;
    return gray == memory->dimension() ? 1 : colour == memory->dimension() ? 3 : 0;
  }
  std::string label_name(int id) const {
    return id >= 0 && id < static_cast<int>(labels.size()) ? labels[id] : "label " + std::to_string(id);
  }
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
  if (options.unknown_distance) {
    if (!(*options.unknown_distance > 0) || !std::isfinite(*options.unknown_distance))
      throw std::invalid_argument("the unknown distance must be a finite number > 0, not " +
                                  std::to_string(*options.unknown_distance));
    config.unknown_distance = options.unknown_distance;
  }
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
    r.label = r.unknown ? data::kUnknownLabel : state_->label_name(p.label);
    for (const memory::Vote& vote : p.votes) {
      r.top_labels.push_back(state_->label_name(vote.label));
      r.top_scores.push_back(vote.share);
    }
    r.confidence = p.confidence;
    r.distance = p.distance;
    results.push_back(r);
  }
  return results;
}

Recognition Recognizer::classify(const cv::Mat& image) { return classify(std::vector<cv::Mat>{image}).front(); }

void Recognizer::teach(const cv::Mat& image, const std::string& label) { teach(std::vector<cv::Mat>{image}, label); }

void Recognizer::teach(const std::vector<cv::Mat>& images, const std::string& label) {
  data::check_label(label);
  if (images.empty()) return;
  runtime::adapt_threads();
  const descriptors::Matrix described = state_->describe(images);
  learner::require_memory_width(*state_->memory, described, images.size() == 1 ? "the image" : "the images");
  auto known = std::find(state_->labels.begin(), state_->labels.end(), label);
  const int id = static_cast<int>(known - state_->labels.begin());
  if (known == state_->labels.end()) state_->labels.push_back(label);
  for (Eigen::Index row = 0; row < described.rows(); ++row)
    state_->memory->insert(described.row(row), id, state_->next_view_id++);
}

void Recognizer::save() const {
  io::write_bundle_memory(state_->bundle, state_->manifest, state_->memory->state(), state_->labels);
}

const std::vector<std::string>& Recognizer::labels() const { return state_->labels; }
std::size_t Recognizer::clusters() const { return state_->memory->size(); }
std::uint32_t Recognizer::model_version() const { return state_->manifest.value("model_version", 0u); }
const fs::path& Recognizer::bundle() const { return state_->bundle; }

}  // namespace ile
