#include "commands.h"
#include "options.h"

#include "ile/data/manifest.h"
#include "ile/descriptors/encoder_descriptor.h"
#include "ile/experiment/spec.h"
#include "ile/io/atomic_file.h"
#include "ile/io/csv.h"
#include "ile/io/output.h"
#include "ile/learner/learner.h"

#include <spdlog/spdlog.h>

#include <cstdlib>
#include <fstream>
#include <memory>
#include <sstream>

namespace ile::cli {

namespace {

struct EmbedOptions {
  std::string arch = "mobilenet_v2";
  descriptors::EncoderConfig encoder;
  std::vector<std::string> images;
  std::filesystem::path manifest;
  std::filesystem::path out;
  bool force = false;
  int threads = 0;
};

// What `ile embed` writes: RFC 4180 with the header path,e0,e1,... (rows end in CRLF); before that, rows of a
// name and numbers without a header.
bool is_embedding_csv(const std::filesystem::path& file) {
  std::ifstream in(file);
  std::string first;
  if (!std::getline(in, first)) return true;  // empty
  if (!first.empty() && first.back() == '\r') first.pop_back();
  if (first.rfind("path,e0", 0) == 0) return first.find_first_not_of("pathe0123456789,") == std::string::npos;
  std::istringstream fields(first);
  std::string field;
  std::getline(fields, field, ',');
  std::size_t numbers = 0;
  for (; std::getline(fields, field, ','); ++numbers) {
    char* end = nullptr;
    std::strtod(field.c_str(), &end);
    if (end == field.c_str() || *end != '\0') return false;
  }
  return numbers > 0;
}

void embed(const EmbedOptions& o) {
  const int threads = runtime::configure_threads(o.threads);
  io::StagedOutput out(o.out, {"an embedding CSV", false, is_embedding_csv, {}}, o.force);
  data::Batch samples;
  if (!o.manifest.empty()) {
    const data::Stream stream = data::manifest_stream(o.manifest);
    for (const data::Batch& batch : stream.train_batches) samples.insert(samples.end(), batch.begin(), batch.end());
    samples.insert(samples.end(), stream.test.begin(), stream.test.end());
  }
  for (const std::string& path : o.images) {
    data::Sample sample;
    sample.path = path;
    sample.origin = path;
    samples.push_back(sample);
  }
  if (samples.empty()) throw CLI::ValidationError("ile embed", "give images or --manifest");

  descriptors::EncoderDescriptor descriptor(o.arch, o.encoder);
  spdlog::info("embedding {} images with {}, {}", samples.size(), descriptor.summary(),
               runtime::threads_summary(threads));
  std::string csv;
  std::size_t done = 0;
  // Chunks bound memory and give progress; describe_all decodes each chunk's images on demand.
  constexpr std::size_t kChunk = 1024;
  for (std::size_t start = 0; start < samples.size(); start += kChunk) {
    const std::size_t count = std::min(kChunk, samples.size() - start);
    runtime::adapt_threads();
    const descriptors::Matrix rows = learner::describe_all(
        dist::alone(), descriptor, count, [&](std::size_t i) { return data::load_image(samples[start + i]); });
    if (start == 0) {
      std::vector<std::string> header{"path"};
      for (Eigen::Index j = 0; j < rows.cols(); ++j) header.push_back("e" + std::to_string(j));
      csv += io::csv_record(header);
    }
    for (std::size_t i = 0; i < count; ++i) {
      const data::Sample& sample = samples[start + i];
      std::vector<std::string> record{sample.path.empty() ? sample.origin : sample.path};
      for (Eigen::Index j = 0; j < rows.cols(); ++j)
        record.push_back(fmt::format("{:.9g}", rows(static_cast<Eigen::Index>(i), j)));
      csv += io::csv_record(record);
    }
    done += count;
    spdlog::info("{}/{} images embedded", done, samples.size());
  }
  io::write_file_atomically(out.path(), csv);
  out.commit();
  spdlog::info("wrote {}", o.out.string());
}

}  // namespace

void add_embed_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "embed", "write one CSV row per image (RFC 4180, header path,e0,e1,...): its path, then its embedding (the same "
      "preprocessing as `ile run`)");
  auto o = std::make_shared<EmbedOptions>();
  command->add_option("--arch", o->arch, "mobilenet_v2, resnet50 or vgg16")
      ->check(CLI::IsMember(encoders::encoder_archs()))
      ->capture_default_str();
  command->add_option("--weights", o->encoder.weights, "ILE weight file (empty = seeded random init)");
  command->add_option("--size", o->encoder.input_size, "input side in pixels")->check(CLI::Range(32, 1024))->capture_default_str();
  command->add_option("--normalize", o->encoder.normalize, "L2-normalise embeddings")->capture_default_str();
  command->add_option("--gap512", o->encoder.gap512, "vgg16: pooled conv features instead of fc7")->capture_default_str();
  command->add_option("--batch", o->encoder.batch_size, "images per forward pass")->check(count_within(1, 4096))->capture_default_str();
  command->add_option("--seed", o->encoder.seed, "seed of the random init when no weights are given")
      ->check(count_within(0, experiment::kMaxSeed))
      ->capture_default_str();
  command->add_option("--manifest", o->manifest, "embed every row of a manifest CSV (train rows, then test rows)");
  command->add_option("--out", o->out, "CSV file to write")->required();
  add_force_flag(*command, o->force);
  command->add_option("images", o->images, "image files")->check(CLI::ExistingFile);
  add_inference_threads_option(*command, o->threads);
  command->callback([o] { embed(*o); });
}

}  // namespace ile::cli
