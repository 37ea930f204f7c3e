#include "ile/data/manifest.h"

#include "ile/data/csv.h"
#include "ile/data/error.h"
#include "ile/data/image_pack.h"
#include "ile/data/label.h"

#include <opencv2/imgcodecs.hpp>

#include <charconv>
#include <fstream>
#include <map>
#include <optional>
#include <sstream>
#include <string_view>

namespace ile::data {
namespace {

namespace fs = std::filesystem;

// Positions of the columns in a row.
struct Columns {
  std::size_t path;
  std::size_t label;
  std::size_t split;
  std::size_t batch;
  std::optional<std::size_t> group;
  std::size_t count;
};

Columns read_header(const CsvRecord& header, const fs::path& csv) {
  std::map<std::string, std::size_t> index_of;
  for (std::size_t i = 0; i < header.fields.size(); ++i) {
    const std::string& name = header.fields[i];
    if (name != "path" && name != "label" && name != "split" && name != "batch" && name != "group") {
      throw InputError(
          csv, header.line,
          "unknown column '" + name + "'; expected path, label, split, batch and optionally group");
    }
    if (!index_of.emplace(name, i).second)
      throw InputError(csv, header.line, "duplicate column '" + name + "'");
  }
  const auto required = [&](const std::string& name) {
    const auto found = index_of.find(name);
    if (found == index_of.end()) throw InputError(csv, header.line, "missing column '" + name + "'");
    return found->second;
  };
  Columns columns{required("path"),  required("label"), required("split"),
                  required("batch"), std::nullopt,      header.fields.size()};
  if (const auto group = index_of.find("group"); group != index_of.end()) columns.group = group->second;
  return columns;
}

std::optional<long long> parse_batch(const std::string& text) {
  long long batch = -1;
  const char* end = text.data() + text.size();
  const auto [parsed_end, error] = std::from_chars(text.data(), end, batch);
  if (text.empty() || error != std::errc() || parsed_end != end || batch < 0) return std::nullopt;
  return batch;
}

std::string read_text(const fs::path& csv) {
  std::error_code error;
  if (!fs::is_regular_file(csv, error)) {
    throw InputError(csv, 0, fs::exists(csv, error) ? "not a regular file" : "file not found");
  }
  std::ifstream in(csv, std::ios::binary);
  if (!in) throw InputError(csv, 0, "cannot open file");
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::string count_of(std::size_t count, const std::string& singular, const std::string& plural) {
  return std::to_string(count) + " " + (count == 1 ? singular : plural);
}

}  // namespace

Stream manifest_stream(const fs::path& csv_file, const std::shared_ptr<const ImagePack>& pack) {
  const std::vector<CsvRecord> records = read_csv_records(read_text(csv_file), csv_file);
  if (records.empty()) {
    throw InputError(csv_file, 0, "empty file; expected a header line such as path,label,split,batch");
  }
  const Columns columns = read_header(records.front(), csv_file);

  LabelSet labels;
  LabelSet groups;
  std::map<long long, Batch> train_batches;  // ordered by batch number, gaps allowed
  Stream stream;
  for (auto record = records.begin() + 1; record != records.end(); ++record) {
    const std::vector<std::string>& fields = record->fields;
    const auto row_error = [&](const std::string& message) {
      return InputError(csv_file, record->line, message);
    };
    if (fields.size() != columns.count) {
      throw row_error("expected " + std::to_string(columns.count) + " fields as in the header, got " +
                      std::to_string(fields.size()));
    }
    const std::string& path = fields[columns.path];
    const std::string& label = fields[columns.label];
    const std::string& split = fields[columns.split];
    if (path.empty()) throw row_error("empty path");
    if (label.empty()) throw row_error("label-free row: the label is empty");
    try {
      check_label(label);
    } catch (const std::invalid_argument& e) {
      throw row_error(e.what());
    }
    const bool train = split == "train";
    if (!train && split != "test") throw row_error("split must be train or test, got '" + split + "'");
    std::optional<long long> batch;
    if (train) {
      batch = parse_batch(fields[columns.batch]);
      if (!batch)
        throw row_error("batch must be a non-negative integer, got '" + fields[columns.batch] + "'");
    }
    // Checked up front so a bad row fails now, not after hours of training on the batches before it.
    Sample sample;
    if (pack) {
      if (!pack->contains(path)) throw row_error("image " + path + " is not in pack " + pack->file().string());
      sample.path = path;
      sample.pack = pack;
    } else {
      const fs::path image_path = csv_file.parent_path() / path;
      std::error_code error;
      if (!fs::is_regular_file(image_path, error))
        throw row_error((fs::exists(image_path, error) ? "not a regular file: " : "image not found: ") +
                        image_path.string());
      if (!cv::haveImageReader(image_path.string())) {
        throw row_error("unknown image format: " + image_path.string());
      }
      sample.path = image_path.string();
    }
    sample.origin = csv_file.string() + ":" + std::to_string(record->line);
    sample.label = labels.id(label);
    if (columns.group && !fields[*columns.group].empty()) sample.group = groups.id(fields[*columns.group]);
    (train ? train_batches[*batch] : stream.test).push_back(std::move(sample));
  }
  if (train_batches.empty()) throw InputError(csv_file, 0, "no train rows");
  if (stream.test.empty()) throw InputError(csv_file, 0, "no test rows");

  for (auto& [number, batch] : train_batches) stream.train_batches.push_back(std::move(batch));
  stream.label_names = labels.names();
  stream.group_names = groups.names();
  stream.description =
      "manifest " + csv_file.string() + ": " + count_of(stream.train_batches.size(), "batch", "batches") +
      ", " + std::to_string(count_train_samples(stream)) + " train, " + std::to_string(stream.test.size()) +
      " test, " + count_of(labels.size(), "label", "labels");
  return stream;
}

}  // namespace ile::data
