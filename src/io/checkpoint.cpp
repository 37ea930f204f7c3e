#include "ile/io/checkpoint.h"

#include "hdf5_file.h"
#include "ile/descriptors/encoder_descriptor.h"
#include "ile/io/atomic_file.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/torch.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <regex>
#include <tuple>

namespace ile::io {
namespace {

namespace fs = std::filesystem;

// A tally as [correct, total].
eval::Tally tally_from(const nlohmann::json& j) {
  eval::Tally t{j.at(0), j.at(1)};
  if (t.correct > t.total) throw std::invalid_argument("a score has more correct answers than tested samples");
  return t;
}

// Tallies by index, sparse: most experiences of a CORe50 NIC stream have no test samples, and the record grows
// by a step's scores per batch. {"size": n, "tested": [[index, correct, total], ...]}.
nlohmann::json tallies_json(const std::vector<eval::Tally>& tallies) {
  nlohmann::json tested = nlohmann::json::array();
  for (std::size_t i = 0; i < tallies.size(); ++i)
    if (tallies[i].total > 0) tested.push_back({i, tallies[i].correct, tallies[i].total});
  return {{"size", tallies.size()}, {"tested", tested}};
}

std::vector<eval::Tally> tallies_from(const nlohmann::json& j) {
  const std::size_t size = j.at("size");
  if (size > (std::size_t{1} << 24)) throw std::invalid_argument("a score list of " + std::to_string(size) + " entries");
  std::vector<eval::Tally> tallies(size);
  for (const nlohmann::json& entry : j.at("tested")) {
    const std::size_t index = entry.at(0);
    if (index >= size) throw std::invalid_argument("a score index beyond its list");
    tallies[index] = tally_from({entry.at(1), entry.at(2)});
  }
  return tallies;
}

nlohmann::json evaluation_json(const eval::Evaluation& e) {
  return {{"accuracy", e.accuracy},
          {"correct", e.correct},
          {"total", e.total},
          {"unknown", e.unknown},
          {"describe", e.describe_seconds},
          {"predict", e.predict_seconds},
          {"per_experience", tallies_json(e.scores.per_experience)},
          {"per_label", tallies_json(e.scores.per_label)},
          {"seen", {e.scores.seen.correct, e.scores.seen.total}}};
}

eval::Evaluation evaluation_from(const nlohmann::json& j) {
  eval::Evaluation e;
  e.accuracy = j.at("accuracy");
  e.correct = j.at("correct");
  e.total = j.at("total");
  e.unknown = j.at("unknown");
  e.describe_seconds = j.at("describe");
  e.predict_seconds = j.at("predict");
  e.scores.per_experience = tallies_from(j.at("per_experience"));
  e.scores.per_label = tallies_from(j.at("per_label"));
  e.scores.seen = tally_from(j.at("seen"));
  return e;
}

descriptors::EncoderDescriptor* encoder_of(learner::Learner& learner) {
  return dynamic_cast<descriptors::EncoderDescriptor*>(&learner.descriptor());
}

at::Generator& default_generator() {
  static at::Generator generator = at::detail::getDefaultCPUGenerator();
  return generator;
}

}  // namespace

// Every field of the record, so that a resumed run's results.json equals an uninterrupted one's.
nlohmann::json run_record_json(const eval::RunRecord& record) {
  nlohmann::json steps = nlohmann::json::array();
  for (const eval::StepRecord& s : record.steps) {
    nlohmann::json step = {{"step", s.step},
                           {"seen_samples", s.seen_samples},
                           {"seen_labels", s.seen_labels},
                           {"clusters", s.clusters},
                           {"stored_bytes", s.stored_bytes},
                           {"train", {s.train.describe, s.train.insert, s.train.update, s.train.reembed}},
                           {"evaluation", evaluation_json(s.evaluation)},
                           {"test_subsample", s.test_subsample}};
    if (s.subsampled) step["subsampled"] = evaluation_json(*s.subsampled);
    steps.push_back(step);
  }
  return {{"seconds", record.seconds},
          {"steps", steps},
          {"confusion", {{"labels", record.confusion.labels()}, {"counts", record.confusion.counts()}}}};
}

eval::RunRecord run_record_from_json(const nlohmann::json& j) {
  eval::RunRecord record;
  record.seconds = j.at("seconds");
  for (const nlohmann::json& step : j.at("steps")) {
    eval::StepRecord s;
    s.step = step.at("step");
    s.seen_samples = step.at("seen_samples");
    s.seen_labels = step.at("seen_labels");
    s.clusters = step.at("clusters");
    s.stored_bytes = step.at("stored_bytes");
    const nlohmann::json& train = step.at("train");
    s.train = {train.at(0), train.at(1), train.at(2), train.at(3)};
    s.evaluation = evaluation_from(step.at("evaluation"));
    s.test_subsample = step.at("test_subsample");
    if (step.contains("subsampled")) s.subsampled = evaluation_from(step.at("subsampled"));
    record.steps.push_back(s);
  }
  const nlohmann::json& confusion = j.at("confusion");
  record.confusion = eval::ConfusionMatrix::from_counts(confusion.at("labels"), confusion.at("counts"));
  return record;
}

namespace hdf5 {

void write_encoder_tensors(Writer& out, const std::string& group, const std::string& arch, const NamedTensors& tensors) {
  out.group(group);
  out.attribute(group, "arch", arch);
  for (const auto& [name, tensor] : tensors) {
    const at::Tensor values = tensor.contiguous();
    std::vector<hsize_t> dims(values.sizes().begin(), values.sizes().end());
    const std::string path = group + "/" + name;
    if (values.scalar_type() == at::kFloat) {
      out.array(path, dims, values.data_ptr<float>());
    } else if (values.scalar_type() == at::kLong) {
      out.array(path, dims, values.data_ptr<int64_t>());
    } else {
      throw std::invalid_argument("encoder tensor " + name + " has an unsupported type");
    }
  }
}

std::pair<std::string, NamedTensors> read_encoder_tensors(const Reader& in, const std::string& group) {
  std::pair<std::string, NamedTensors> read{in.string_attribute(group, "arch"), {}};
  for (const std::string& name : in.children(group)) {
    const std::string path = group + "/" + name;
    std::vector<hsize_t> shape;
    at::Tensor tensor;
    if (in.is_float(path)) {
      const std::vector<float> values = in.array<float>(path, &shape);
      tensor = torch::from_blob(const_cast<float*>(values.data()), std::vector<int64_t>(shape.begin(), shape.end()),
                                torch::kFloat)
                   .clone();
    } else {
      const std::vector<std::int64_t> values = in.array<std::int64_t>(path, &shape);
      tensor = torch::from_blob(const_cast<std::int64_t*>(values.data()),
                                std::vector<int64_t>(shape.begin(), shape.end()), torch::kLong)
                   .clone();
    }
    read.second.emplace_back(name, tensor);
  }
  return read;
}

void write_memory_state(Writer& out, const std::string& group, const memory::MemoryState& m) {
  out.group(group);
  const hsize_t n = m.clusters.size();
  out.array(group + "/centroids", {n, static_cast<hsize_t>(m.centroids.cols())}, m.centroids.data());
  std::vector<std::int32_t> labels, scores;
  std::vector<std::uint64_t> view_ids, orders;
  for (const memory::Cluster& cluster : m.clusters) {
    labels.push_back(cluster.label);
    scores.push_back(cluster.score);
    view_ids.push_back(cluster.view_id);
    orders.push_back(cluster.order);
  }
  out.array(group + "/labels", {n}, labels.data());
  out.array(group + "/scores", {n}, scores.data());
  out.array(group + "/view_ids", {n}, view_ids.data());
  out.array(group + "/orders", {n}, orders.data());
  out.attribute(group, "next_order", static_cast<std::int64_t>(m.next_order));
  out.attribute(group, "full_inserts", static_cast<std::int64_t>(m.full_inserts));
  out.text(group + "/random_state", m.random_state);
}

memory::MemoryState read_memory_state(const Reader& in, const std::string& group) {
  memory::MemoryState m;
  if (in.dims(group + "/centroids").size() != 2)
    throw std::runtime_error(in.file().string() + ": " + group + "/centroids is not a matrix");
  std::vector<hsize_t> dims;
  const std::vector<float> centroids = in.array<float>(group + "/centroids", &dims);
  const std::vector<std::int32_t> labels = in.array<std::int32_t>(group + "/labels");
  const std::vector<std::int32_t> scores = in.array<std::int32_t>(group + "/scores");
  const std::vector<std::uint64_t> view_ids = in.array<std::uint64_t>(group + "/view_ids");
  const std::vector<std::uint64_t> orders = in.array<std::uint64_t>(group + "/orders");
  const std::size_t n = dims[0];
  if (labels.size() != n || scores.size() != n || view_ids.size() != n || orders.size() != n)
    throw std::runtime_error(in.file().string() + ": memory arrays of different lengths");
  m.centroids = memory::Matrix(static_cast<Eigen::Index>(n), static_cast<Eigen::Index>(dims[1]));
  if (!centroids.empty()) std::memcpy(m.centroids.data(), centroids.data(), centroids.size() * sizeof(float));
  for (std::size_t i = 0; i < n; ++i) m.clusters.push_back({labels[i], scores[i], view_ids[i], orders[i]});
  m.next_order = static_cast<std::uint64_t>(in.int_attribute(group, "next_order"));
  m.full_inserts = static_cast<std::uint64_t>(in.int_attribute(group, "full_inserts"));
  m.random_state = in.text(group + "/random_state");
  return m;
}

NamedTensors encoder_tensors_of(descriptors::EncoderDescriptor& encoder) {
  NamedTensors tensors;
  for (const auto& item : encoder.encoder().named_parameters(true))
    tensors.emplace_back(item.key(), item.value().detach().clone());
  for (const auto& item : encoder.encoder().named_buffers(true)) tensors.emplace_back(item.key(), item.value().clone());
  return tensors;
}

void write_views(Writer& out, const std::string& group, const Views& views, std::uint64_t next_id) {
  out.group(group);
  std::vector<std::uint64_t> ids;
  std::vector<std::int32_t> view_labels, shapes;
  std::vector<std::uint8_t> pixels;
  for (const auto& [id, view] : views) {
    ids.push_back(id);
    view_labels.push_back(view.label);
    shapes.insert(shapes.end(), {view.image.rows, view.image.cols, view.image.channels()});
    const cv::Mat image = view.image.isContinuous() ? view.image : view.image.clone();
    pixels.insert(pixels.end(), image.data, image.data + image.total() * image.elemSize());
  }
  out.array(group + "/ids", {ids.size()}, ids.data());
  out.array(group + "/labels", {ids.size()}, view_labels.data());
  out.array(group + "/shapes", {ids.size(), 3}, shapes.data());
  out.array(group + "/pixels", {pixels.size()}, pixels.data());
  out.attribute(group, "next_id", static_cast<std::int64_t>(next_id));
}

std::pair<std::uint64_t, Views> read_views(const Reader& in, const std::string& group) {
  const std::string file = in.file().string();
  const std::vector<std::uint64_t> ids = in.array<std::uint64_t>(group + "/ids");
  const std::vector<std::int32_t> view_labels = in.array<std::int32_t>(group + "/labels");
  const std::vector<std::int32_t> shapes = in.array<std::int32_t>(group + "/shapes");
  const std::vector<std::uint8_t> pixels = in.array<std::uint8_t>(group + "/pixels");
  if (view_labels.size() != ids.size() || shapes.size() != 3 * ids.size())
    throw std::runtime_error(file + ": view arrays of different lengths");
  Views views;
  std::size_t offset = 0;
  for (std::size_t i = 0; i < ids.size(); ++i) {
    const int rows = shapes[3 * i], cols = shapes[3 * i + 1], channels = shapes[3 * i + 2];
    const std::size_t bytes = static_cast<std::size_t>(rows) * cols * channels;
    if (rows <= 0 || cols <= 0 || (channels != 1 && channels != 3) || offset + bytes > pixels.size())
      throw std::runtime_error(file + ": view " + std::to_string(ids[i]) + " has a bad shape");
    cv::Mat image(rows, cols, CV_8UC(channels));
    std::memcpy(image.data, pixels.data() + offset, bytes);
    offset += bytes;
    views.emplace_back(ids[i], learner::ViewStore::View{image, view_labels[i]});
  }
  const std::int64_t next_id = in.int_attribute(group, "next_id");
  // Ids count views; one near overflow can only be damage, and would wrap after a few more batches.
  if (next_id < 0 || next_id > (std::int64_t{1} << 53))
    throw std::runtime_error(file + ": view id counter " + std::to_string(next_id) + " is out of range");
  for (const auto& [id, view] : views)
    if (id >= static_cast<std::uint64_t>(next_id))
      throw std::runtime_error(file + ": view id " + std::to_string(id) + " is not below the counter " +
                               std::to_string(next_id));
  return {static_cast<std::uint64_t>(next_id), std::move(views)};
}

at::Tensor torch_generator_state() {
  std::lock_guard<std::mutex> lock(default_generator().mutex());
  return default_generator().get_state();
}

void set_torch_generator_state(const at::Tensor& state) {
  std::lock_guard<std::mutex> lock(default_generator().mutex());
  default_generator().set_state(state);
}

void write_torch_generator(Writer& out, const std::string& dataset, const at::Tensor& state) {
  const at::Tensor bytes = state.contiguous();
  out.array(dataset, {static_cast<hsize_t>(bytes.numel())}, bytes.data_ptr<std::uint8_t>());
}

at::Tensor read_torch_generator(const Reader& in, const std::string& dataset) {
  std::vector<std::uint8_t> state = in.array<std::uint8_t>(dataset);
  return torch::from_blob(state.data(), {static_cast<int64_t>(state.size())}, torch::kUInt8).clone();
}

}  // namespace hdf5

Checkpoint capture_checkpoint(learner::Learner& learner, const train::TwoPhaseFinetuner* finetuner,
                              const nlohmann::json& config, const std::string& variant,
                              const std::vector<std::string>& label_names, const eval::RunRecord& record) {
  Checkpoint c;
  c.config = config;
  c.variant = variant;
  c.label_names = label_names;
  c.record = record;
  c.memory = learner.memory().state();
  c.next_view_id = learner.views().next_id();
  for (std::uint64_t id : learner.views().ids()) c.views.emplace_back(id, learner.views().at(id));
  if (descriptors::EncoderDescriptor* encoder = encoder_of(learner)) {
    c.encoder_arch = encoder->encoder().arch();
    c.encoder_tensors = hdf5::encoder_tensors_of(*encoder);
  }
  if (finetuner != nullptr) c.finetune_epochs_run = finetuner->epochs_run();
  c.torch_generator = hdf5::torch_generator_state();
  return c;
}

void restore_encoder(descriptors::EncoderDescriptor& encoder,
                     const std::vector<std::pair<std::string, at::Tensor>>& tensors) {
  encoders::EncoderImpl& module = encoder.encoder();
  // The head grows with the labels: size it as stored before copying (its name is torchvision's).
  std::string head_weight;
  for (const auto& item : module.named_parameters(true))
    if (item.value().is_same(module.head()->weight)) head_weight = item.key();
  for (const auto& [name, tensor] : tensors)
    if (name == head_weight) module.set_num_classes(tensor.size(0));
  torch::NoGradGuard no_grad;
  auto parameters = module.named_parameters(true);
  auto buffers = module.named_buffers(true);
  std::size_t restored = 0;
  for (const auto& [name, tensor] : tensors) {
    at::Tensor* target = parameters.find(name);
    if (target == nullptr) target = buffers.find(name);
    // A 0-d tensor (BatchNorm's num_batches_tracked) is stored with shape [1].
    if (target == nullptr || (target->sizes() != tensor.sizes() && !(target->dim() == 0 && tensor.numel() == 1)))
      throw std::invalid_argument("encoder tensor " + name + " does not fit this " + module.arch());
    target->copy_(tensor.reshape(target->sizes()));
    ++restored;
  }
  if (restored != parameters.size() + buffers.size())
    throw std::invalid_argument("the encoder's tensors are incomplete");
  encoder.mark_changed();
}

void restore_checkpoint(const Checkpoint& c, learner::Learner& learner, train::TwoPhaseFinetuner* finetuner) {
  descriptors::EncoderDescriptor* encoder = encoder_of(learner);
  if ((encoder == nullptr) != c.encoder_arch.empty() || (encoder && encoder->encoder().arch() != c.encoder_arch)) {
    throw std::invalid_argument("checkpoint: its descriptor (" + (c.encoder_arch.empty() ? "static" : c.encoder_arch) +
                                ") is not this run's");
  }
  if (encoder != nullptr) restore_encoder(*encoder, c.encoder_tensors);
  learner.restore(c.memory, c.next_view_id, c.views);
  if (finetuner != nullptr) finetuner->set_epochs_run(c.finetune_epochs_run);
  hdf5::set_torch_generator_state(c.torch_generator);
}

void write_checkpoint(const fs::path& file, const Checkpoint& c) {
  const std::string image = hdf5::translate_errors(file, "cannot write checkpoint", [&] {
    hdf5::Writer out;
    out.attribute("/", "format", std::string(kCheckpointFormat));
    out.attribute("/", "version", std::int64_t{kCheckpointVersion});
    out.attribute("/", "variant", c.variant);
    out.attribute("/", "batches_done", static_cast<std::int64_t>(c.record.steps.size()));
    out.text("/config.json", c.config.dump());
    out.text("/record.json", run_record_json(c.record).dump());
    out.text("/labels.json", nlohmann::json(c.label_names).dump());

    hdf5::write_memory_state(out, "/memory", c.memory);

    hdf5::write_views(out, "/views", c.views, c.next_view_id);

    if (!c.encoder_arch.empty()) hdf5::write_encoder_tensors(out, "/encoder", c.encoder_arch, c.encoder_tensors);
    out.group("/rng");
    hdf5::write_torch_generator(out, "/rng/torch_cpu", c.torch_generator);
    out.attribute("/rng", "finetune_epochs_run", static_cast<std::int64_t>(c.finetune_epochs_run));
    return out.bytes();
  });
  write_file_atomically(file, image);
}

Checkpoint read_checkpoint(const fs::path& file) {
  const hdf5::Reader in(file);
  if (!in.has_attribute("/", "format") || in.string_attribute("/", "format") != kCheckpointFormat)
    throw std::runtime_error(file.string() + ": not an ILE checkpoint");
  const std::int64_t version = in.int_attribute("/", "version");
  if (version != kCheckpointVersion) {
    throw std::runtime_error(file.string() + ": checkpoint format version " + std::to_string(version) +
                             "; this ile reads version " + std::to_string(kCheckpointVersion));
  }
  Checkpoint c;
  try {
    c.config = nlohmann::json::parse(in.text("/config.json"));
    c.record = run_record_from_json(nlohmann::json::parse(in.text("/record.json")));
    c.label_names = nlohmann::json::parse(in.text("/labels.json")).get<std::vector<std::string>>();
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error(file.string() + ": unreadable run record: " + e.what());
  }
  c.variant = in.string_attribute("/", "variant");
  if (static_cast<std::size_t>(in.int_attribute("/", "batches_done")) != c.record.steps.size())
    throw std::runtime_error(file.string() + ": the batch count disagrees with the run record");

  c.memory = hdf5::read_memory_state(in, "/memory");

  std::tie(c.next_view_id, c.views) = hdf5::read_views(in, "/views");

  if (in.exists("/encoder")) std::tie(c.encoder_arch, c.encoder_tensors) = hdf5::read_encoder_tensors(in, "/encoder");
  c.torch_generator = hdf5::read_torch_generator(in, "/rng/torch_cpu");
  c.finetune_epochs_run = static_cast<std::uint64_t>(in.int_attribute("/rng", "finetune_epochs_run"));
  return c;
}

CheckpointFolder::CheckpointFolder(fs::path dir, std::size_t keep) : dir_(std::move(dir)), keep_(std::max<std::size_t>(1, keep)) {}

std::vector<fs::path> CheckpointFolder::all() const {
  static const std::regex kName(R"(step-(\d{6,18})\.h5)");  // 18 digits cannot overflow
  std::vector<std::pair<std::size_t, fs::path>> numbered;
  std::error_code error;
  if (!fs::is_directory(dir_, error)) return {};
  for (const fs::directory_entry& entry : fs::directory_iterator(dir_)) {
    std::smatch match;
    const std::string name = entry.path().filename().string();
    if (std::regex_match(name, match, kName)) numbered.emplace_back(std::stoul(match[1]), entry.path());
  }
  std::sort(numbered.begin(), numbered.end());
  std::vector<fs::path> files;
  for (auto& [number, path] : numbered) files.push_back(path);
  return files;
}

fs::path CheckpointFolder::save(const Checkpoint& checkpoint) {
  fs::create_directories(dir_);
  char name[32];
  std::snprintf(name, sizeof name, "step-%06zu.h5", checkpoint.record.steps.size());
  const fs::path file = dir_ / name;
  write_checkpoint(file, checkpoint);
  const std::vector<fs::path> files = all();
  for (std::size_t i = 0; i + keep_ < files.size(); ++i) fs::remove(files[i]);
  return file;
}

std::optional<std::pair<fs::path, Checkpoint>> CheckpointFolder::newest_valid(
    const std::function<void(const fs::path&, const std::string&)>& skipped) const {
  std::error_code error;
  if (fs::is_directory(dir_, error)) {
    for (const fs::directory_entry& entry : fs::directory_iterator(dir_))
      if (entry.path().filename().string().find(".tmp.") != std::string::npos) fs::remove(entry.path());
  }
  const std::vector<fs::path> files = all();
  for (auto file = files.rbegin(); file != files.rend(); ++file) {
    try {
      return std::make_pair(*file, read_checkpoint(*file));
    } catch (const std::exception& e) {
      if (skipped) skipped(*file, e.what());
    }
  }
  return std::nullopt;
}

}  // namespace ile::io
