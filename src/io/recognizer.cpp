#include "ile/io/recognizer.h"

#include "hdf5_file.h"
#include "ile/data/label.h"
#include "ile/io/atomic_file.h"
#include "ile/io/bundle.h"
#include "ile/learner/learner.h"

#include "ile/data/clock.h"
#include "ile/descriptors/encoder_descriptor.h"
#include "ile/io/checkpoint.h"
#include "ile/train/finetuner.h"
#include "ile/vision/image.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <stdexcept>
#include <thread>
#include <unordered_map>

#include <ATen/Parallel.h>
#include <opencv2/imgproc.hpp>
#include <spdlog/spdlog.h>

namespace ile {
namespace {

namespace fs = std::filesystem;

// Thrown from a retrain's progress callback when its reporter cancels; caught by retrain.
struct RetrainCancelled {};

std::size_t pixel_bytes(const cv::Mat& image) { return image.total() * image.elemSize(); }

}  // namespace

struct Recognizer::State {
  // Held by every member but for a retrain's training and re-embedding, which work on copies.
  mutable std::mutex mutex;
  fs::path bundle;
  nlohmann::json manifest;
  std::vector<std::string> labels;
  std::unique_ptr<memory::ClusterMemory> memory;
  std::uint64_t next_view_id = 0;  // without views
  // The descriptor the run learned with: a static one, or the C++ encoder holding the bundle's tensors.
  descriptors::DescriptorConfig descriptor_config;
  std::unique_ptr<descriptors::Descriptor> descriptor;

  // A bundle with views: the views of the clusters (those taught here too), what a retrain continues from, and
  // whether the encoder changed since the bundle's was written.
  std::optional<learner::ViewStore> views;
  train::FinetuneConfig finetune;  // its epochs run so far: the manifest's finetune.epochs_run
  at::Tensor torch_generator;
  // Changes since the bundle's files were written, counted, so that a save taken while another change came in
  // leaves that one to the next save.
  std::uint64_t encoder_changes = 0, encoder_saved = 0, generator_changes = 0, generator_saved = 0;
  // The pixel bytes of each view in the bundle's views files, by id, those no cluster refers to any more too: a
  // save writes only the views not among them, or all (the files replaced) once the others outweigh the live.
  std::unordered_map<std::uint64_t, std::size_t> views_on_disk;
  std::atomic<bool> retraining{false};
  std::atomic<bool> cancel{false};  // set when the Recognizer goes: the retrain under way stops
  std::thread retraining_thread;
  // One save at a time; held without `mutex` while the files are written, so that classify goes on.
  std::mutex saving;

  // What a retrain starts from, copied under the lock.
  struct RetrainStart {
    std::vector<std::pair<std::string, at::Tensor>> tensors;
    std::vector<cv::Mat> views;
    std::vector<int> labels;
    std::vector<std::uint64_t> view_ids;
    train::FinetuneConfig finetune;
    std::uint64_t epochs_run = 0;
    at::Tensor generator;
  };
  // Trains a copy of the encoder on `start`, re-embeds, then swaps under the lock (in the retraining thread).
  RetrainOutcome retrain(RetrainStart& start, const RetrainReporter& progress);

  ~State() {
    if (retraining_thread.joinable()) {
      cancel = true;
      retraining_thread.join();
    }
  }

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
  // Inserts the described views as clusters of label `id`, keeping the views' images when the bundle has views.
  void insert(const descriptors::Matrix& described, const std::vector<cv::Mat>& images, int id) {
    for (Eigen::Index row = 0; row < described.rows(); ++row) {
      const std::uint64_t view_id =
          views ? views->add(as_encoded(images[static_cast<std::size_t>(row)]), id) : next_view_id++;
      for (const std::uint64_t dropped : memory->insert(described.row(row), id, view_id))
        if (views) views->erase(dropped);
    }
  }
  // A view to keep for retraining, at the size the encoder resizes it to when that is smaller (a camera's 640 x
  // 480 frame is 300 times a 32 px view): resizing it again changes nothing, so the encoder makes the same input
  // of either.
  cv::Mat as_encoded(const cv::Mat& image) const {
    const int side = descriptor_config.encoder.input_size;
    return image.total() > static_cast<std::size_t>(side) * side ? vision::resize_square(image, side) : image;
  }
  io::BundleViews bundle_views(const std::vector<std::uint64_t>& ids) const {
    io::BundleViews out;
    for (const std::uint64_t id : ids) out.views.emplace_back(id, views->at(id));
    out.next_id = views->next_id();
    out.torch_generator = torch_generator;
    return out;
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
  runtime::configure_threads(options.threads);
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
    if (!(*options.unknown_distance >= 0) || !std::isfinite(*options.unknown_distance))
      throw std::invalid_argument("the unknown distance must be a finite number >= 0 (0: off), not " +
                                  std::to_string(*options.unknown_distance));
    config.unknown_distance = *options.unknown_distance > 0 ? options.unknown_distance : std::nullopt;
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
  state->descriptor_config = descriptor;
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
  if (files.count("views") > 0) {
    std::vector<fs::path> views_files;
    for (const std::string& role : io::views_roles(manifest)) views_files.push_back(files.at(role));
    io::BundleViews views = io::read_bundle_views(views_files);
    const std::string views_file = files.at("views").string();
    std::set<std::uint64_t> referenced;
    for (const memory::Cluster& cluster : state->memory->clusters()) referenced.insert(cluster.view_id);
    std::vector<std::pair<std::uint64_t, learner::ViewStore::View>> live;
    for (auto& view : views.views) {
      state->views_on_disk[view.first] = pixel_bytes(view.second.image);
      if (referenced.count(view.first) > 0) live.push_back(std::move(view));
    }
    state->views.emplace();
    try {
      state->views->restore(views.next_id, std::move(live));
    } catch (const std::invalid_argument& e) {  // an id above the counter
      throw std::runtime_error(views_file + ": " + e.what());
    }
    for (const memory::Cluster& cluster : state->memory->clusters()) {
      if (!state->views->contains(cluster.view_id))
        throw std::runtime_error(views_file + ": the view of cluster " + std::to_string(cluster.view_id) + " is not stored");
      if (state->views->at(cluster.view_id).label != cluster.label)
        throw std::runtime_error(views_file + ": view " + std::to_string(cluster.view_id) + " has label " +
                                 std::to_string(state->views->at(cluster.view_id).label) + ", its cluster " +
                                 std::to_string(cluster.label));
    }
    state->torch_generator = views.torch_generator;
    state->finetune = io::finetune_config_from({{"train", manifest.at("finetune")}});
  }
  // A manifest whose descriptor does not describe views to the memory's width (an edit, a mix-up of files) would
  // make every classify fail, blaming the image: refused here, naming both.
  if (state->memory->size() > 0) {
    const auto width = static_cast<std::size_t>(
        state->describe({cv::Mat(64, 64, CV_8UC3, cv::Scalar::all(128))}).cols());
    if (width != state->memory->dimension())
      throw std::runtime_error((bundle / "manifest.json").string() + ": descriptor " + descriptor.kind + " (size " +
                               std::to_string(descriptor.size) + ") describes views to " + std::to_string(width) +
                               " values, but " + memory_file.filename().string() + " holds " +
                               std::to_string(state->memory->dimension()) + "-value descriptors");
  }
  if (runtime::threads_follow_load()) {  // auto: no more threads than make one classify faster
    cv::Mat probe(128, 128, CV_8UC3);
    cv::randu(probe, 0, 255);
    runtime::limit_auto_threads(runtime::fastest_threads([&] {
      const descriptors::Matrix described = state->describe({probe});
      if (state->memory->size() > 0) state->memory->predict(described);  // of the memory's width, checked above
    }));
  }
  spdlog::info("bundle {}: {} labels, {} clusters{}, {}", bundle.string(), state->labels.size(),
               state->memory->size(), state->views ? " with their views" : "",
               runtime::threads_summary(at::get_num_threads()));
  return Recognizer(std::move(state));
}

std::vector<Recognition> Recognizer::classify(const std::vector<cv::Mat>& images) {
  std::vector<Recognition> results;
  if (images.empty()) return results;
  const std::lock_guard<std::mutex> lock(state_->mutex);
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
    r.model_version = state_->manifest.value("model_version", 0u);
    results.push_back(r);
  }
  return results;
}

Recognition Recognizer::classify(const cv::Mat& image) { return classify(std::vector<cv::Mat>{image}).front(); }

void Recognizer::teach(const cv::Mat& image, const std::string& label) { teach(std::vector<cv::Mat>{image}, label); }

void Recognizer::teach(const std::vector<cv::Mat>& images, const std::string& label) {
  data::check_label(label);
  if (images.empty()) return;
  const std::lock_guard<std::mutex> lock(state_->mutex);
  runtime::adapt_threads();
  const descriptors::Matrix described = state_->describe(images);
  learner::require_memory_width(*state_->memory, described, images.size() == 1 ? "the image" : "the images");
  auto known = std::find(state_->labels.begin(), state_->labels.end(), label);
  const int id = static_cast<int>(known - state_->labels.begin());
  if (known == state_->labels.end()) state_->labels.push_back(label);
  state_->insert(described, images, id);
}

void Recognizer::save() const {
  State& s = *state_;
  const std::lock_guard<std::mutex> saving(s.saving);
  // What to write, taken under the lock (the views' images are shared, not copied); written without it. The
  // manifest's model_version and finetune.epochs_run change only with the encoder, which is written with them.
  nlohmann::json manifest;
  memory::MemoryState memory;
  std::vector<std::string> labels;
  io::BundleViews views;  // all, or those added
  bool all_views = false;
  std::vector<std::pair<std::string, at::Tensor>> encoder;
  std::uint64_t encoder_changes = 0, generator_changes = 0;
  {
    const std::lock_guard<std::mutex> lock(s.mutex);
    manifest = s.manifest;
    memory = s.memory->state();
    labels = s.labels;
    encoder_changes = s.encoder_changes;
    generator_changes = s.generator_changes;
    if (s.views) {
      std::size_t on_disk = 0, live_on_disk = 0;
      for (const auto& view : s.views_on_disk) on_disk += view.second;
      std::vector<std::uint64_t> added;
      const std::vector<std::uint64_t> ids = s.views->ids();
      for (const std::uint64_t id : ids) {
        const auto found = s.views_on_disk.find(id);
        if (found == s.views_on_disk.end()) added.push_back(id);
        else live_on_disk += found->second;
      }
      // The generator is kept with all the views (a retrain changes it, and retraining costs far more).
      all_views = generator_changes != s.generator_saved || on_disk - live_on_disk > live_on_disk;
      views = s.bundle_views(all_views ? ids : added);
    }
    if (encoder_changes != s.encoder_saved)
      encoder = io::hdf5::encoder_tensors_of(dynamic_cast<descriptors::EncoderDescriptor&>(*s.descriptor));
  }
  io::BundleUpdate update{memory, labels};
  if (all_views) update.views = &views;
  else if (!views.views.empty()) update.added_views = &views;
  if (!encoder.empty()) update.encoder = &encoder;
  // What the bundle on disk now holds, once its manifest is committed (also when the save failed after that).
  const auto record = [&] {
    const std::lock_guard<std::mutex> lock(s.mutex);
    s.manifest["files"] = manifest["files"];
    s.manifest["generation"] = manifest["generation"];
    s.encoder_saved = encoder_changes;
    s.generator_saved = generator_changes;
    if (all_views) s.views_on_disk.clear();
    for (const auto& [id, view] : views.views) s.views_on_disk[id] = pixel_bytes(view.image);
  };
  const nlohmann::json generation_before = manifest.value("generation", nlohmann::json(0));
  try {
    io::write_bundle_update(s.bundle, manifest, update);
  } catch (const std::exception&) {
    if (manifest.value("generation", nlohmann::json(0)) != generation_before) record();
    throw;
  }
  record();
}

std::future<RetrainOutcome> Recognizer::retrain(const RetrainOptions& options, RetrainReporter progress) {
  State& s = *state_;
  if (options.threads < 1 || options.threads > runtime::kMostThreads)
    throw std::invalid_argument("retrain: threads must be from 1 to " + std::to_string(runtime::kMostThreads) +
                                ", not " + std::to_string(options.threads));
  if (options.head_epochs.value_or(0) < 0 || options.all_epochs.value_or(0) < 0)
    throw std::invalid_argument("retrain: epochs must be >= 0");
  if (s.retraining.exchange(true)) throw std::logic_error(s.bundle.string() + ": a retrain is already running");
  struct Flag {  // cleared unless the retraining thread took it over
    State& s;
    bool armed = true;
    ~Flag() {
      if (armed) s.retraining = false;
    }
  } flag{s};
  // What the retrain starts from, copied, so that the others go on meanwhile.
  auto start = std::make_shared<State::RetrainStart>();
  {
    const std::lock_guard<std::mutex> lock(s.mutex);
    if (!s.views)
      throw std::logic_error(s.bundle.string() + " holds no views to retrain on: export it with `ile export --with-views`");
    if (s.memory->size() < 2)
      throw std::logic_error(s.bundle.string() + ": a retrain needs at least 2 views (BatchNorm), the memory has " +
                             std::to_string(s.memory->size()));
    start->tensors = io::hdf5::encoder_tensors_of(dynamic_cast<descriptors::EncoderDescriptor&>(*s.descriptor));
    for (const memory::Cluster& cluster : s.memory->clusters()) {
      const learner::ViewStore::View& view = s.views->at(cluster.view_id);
      start->views.push_back(view.image);
      start->labels.push_back(view.label);
      start->view_ids.push_back(cluster.view_id);
    }
    start->finetune = s.finetune;
    if (options.head_epochs) start->finetune.head_epochs = *options.head_epochs;
    if (options.all_epochs) start->finetune.all_epochs = *options.all_epochs;
    start->epochs_run = s.manifest.at("finetune").at("epochs_run");
    start->generator = s.torch_generator;
  }
  if (s.retraining_thread.joinable()) s.retraining_thread.join();  // the last retrain's, which has ended
  s.cancel = false;
  std::promise<RetrainOutcome> promise;
  std::future<RetrainOutcome> outcome = promise.get_future();
  s.retraining_thread = std::thread([&s, start, threads = options.threads, progress = std::move(progress),
                                     promise = std::move(promise)]() mutable {
    runtime::set_threads_of_this_thread(threads);
    try {
      RetrainOutcome done = s.retrain(*start, progress);
      s.retraining = false;  // before the caller hears: it may retrain again at once
      promise.set_value(done);
    } catch (...) {
      s.retraining = false;
      promise.set_exception(std::current_exception());
    }
  });
  flag.armed = false;
  return outcome;
}

RetrainOutcome Recognizer::State::retrain(RetrainStart& start_state, const RetrainReporter& progress) {
  const auto start = std::chrono::steady_clock::now();
  const std::vector<cv::Mat>& views = start_state.views;
  const train::FinetuneConfig& finetune = start_state.finetune;
  // Progress over the whole retrain, weighing each part by its forward passes (a backward counts two).
  const double n = static_cast<double>(views.size());
  const double features = n, head = 0.05 * n * finetune.head_epochs, all = 3 * n * finetune.all_epochs, reembed = n;
  const double total = std::max(1.0, features + head + all + reembed);
  const auto report = [&](const char* phase, double before, double part, std::size_t done_count, std::size_t of) {
    if (cancel) throw RetrainCancelled{};
    if (!progress) return;
    const double fraction = std::min(1.0, (before + (of == 0 ? part : part * done_count / of)) / total);
    const double elapsed = seconds_since(start);
    const double eta = fraction > 0 ? elapsed * (1 - fraction) / fraction : 0;
    if (!progress({phase, static_cast<float>(fraction), static_cast<float>(eta)})) throw RetrainCancelled{};
  };

  RetrainOutcome outcome;
  outcome.views = views.size();
  try {
    auto trained = descriptors::make_descriptor(descriptor_config);
    auto& encoder = dynamic_cast<descriptors::EncoderDescriptor&>(*trained);
    io::restore_encoder(encoder, start_state.tensors);
    at::Generator generator = at::detail::createCPUGenerator();
    generator.set_state(start_state.generator);
    encoder.encoder().set_generator(generator);
    train::TwoPhaseFinetuner finetuner(encoder, finetune);
    finetuner.set_epochs_run(start_state.epochs_run);
    finetuner.set_progress(
        {[&](std::size_t d, std::size_t t) { report("features", 0, features, d, t); },
         [&](std::size_t d, std::size_t t) { report("head", features, head, d, t); },
         [&](std::size_t d, std::size_t t) { report("all layers", features + head, all, d, t); }});
    finetuner.update(views, start_state.labels);
    const at::Tensor generator_state = generator.get_state();
    const descriptors::Matrix embedded =
        learner::describe_all(dist::alone(), encoder, views.size(), [&](std::size_t i) { return views[i]; },
                              [&](std::size_t d, std::size_t t) { report("re-embedding", total - reembed, reembed, d, t); });
    std::unordered_map<std::uint64_t, Eigen::Index> row_of;
    for (std::size_t i = 0; i < start_state.view_ids.size(); ++i)
      row_of[start_state.view_ids[i]] = static_cast<Eigen::Index>(i);

    const std::lock_guard<std::mutex> lock(mutex);
    // The clusters now: those taught during the retrain are described with the new encoder here.
    const std::vector<memory::Cluster>& clusters = memory->clusters();
    std::vector<cv::Mat> taught;
    for (const memory::Cluster& cluster : clusters)
      if (row_of.count(cluster.view_id) == 0) taught.push_back(this->views->at(cluster.view_id).image);
    const descriptors::Matrix taught_embedded = taught.empty() ? descriptors::Matrix() : encoder.describe(taught);
    descriptors::Matrix centroids(static_cast<Eigen::Index>(clusters.size()), embedded.cols());
    Eigen::Index next_taught = 0;
    for (std::size_t i = 0; i < clusters.size(); ++i) {
      const auto found = row_of.find(clusters[i].view_id);
      centroids.row(static_cast<Eigen::Index>(i)) =
          found != row_of.end() ? embedded.row(found->second) : taught_embedded.row(next_taught++);
    }
    if (!centroids.allFinite()) throw std::runtime_error("retrain: the re-embedded views are not all finite");
    memory->set_centroids(std::move(centroids));
    descriptor = std::move(trained);
    manifest["finetune"]["epochs_run"] = finetuner.epochs_run();
    torch_generator = generator_state;
    ++encoder_changes;
    ++generator_changes;
    manifest["model_version"] = manifest.value("model_version", 0u) + 1;
    outcome.completed = true;
    outcome.model_version = manifest["model_version"];
  } catch (const RetrainCancelled&) {
    const std::lock_guard<std::mutex> lock(mutex);
    outcome.model_version = manifest.value("model_version", 0u);
  }
  outcome.seconds = seconds_since(start);
  return outcome;
}

bool Recognizer::has_views() const { return state_->views.has_value(); }

std::vector<std::string> Recognizer::labels() const {
  const std::lock_guard<std::mutex> lock(state_->mutex);
  return state_->labels;
}
std::size_t Recognizer::clusters() const {
  const std::lock_guard<std::mutex> lock(state_->mutex);
  return state_->memory->size();
}
std::uint32_t Recognizer::model_version() const {
  const std::lock_guard<std::mutex> lock(state_->mutex);
  return state_->manifest.value("model_version", 0u);
}
const fs::path& Recognizer::bundle() const { return state_->bundle; }

}  // namespace ile
