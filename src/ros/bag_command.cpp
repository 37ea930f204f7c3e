// `ile data bag`: the frames of a rosbag recording, annotated by time ranges, as a manifest `ile run` learns from.
#include "bag_command.h"

#include "image_message.h"

#include "cli/options.h"
#include "cli/progress.h"
#include "ile/data/csv.h"
#include "ile/data/error.h"
#include "ile/data/label.h"
#include "ile/io/atomic_file.h"
#include "ile/io/csv.h"
#include "ile/io/output.h"

#include <opencv2/imgcodecs.hpp>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <fstream>
#include <memory>
#include <set>
#include <sstream>

namespace ile::ros {
namespace {

namespace fs = std::filesystem;

struct BagOptions {
  fs::path bag;
  std::string topic;
  fs::path labels;
  fs::path out;
  int test_every = 5;
  bool force = false;
  bool quiet = false;
};

// A line of the labels file: frames recorded from `start` to `end` seconds after the bag's start show `label`.
struct LabelRange {
  double start;
  double end;
  std::string label;
  std::size_t line;
};

double seconds_in(const std::string& text, const fs::path& file, std::size_t line, const std::string& column) {
  double value = 0;
  const auto [end, error] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (error != std::errc() || end != text.data() + text.size() || !std::isfinite(value) || value < 0)
    throw data::InputError(file, line, column + " must be a number of seconds >= 0, not '" + text + "'");
  return value;
}

std::vector<LabelRange> read_label_ranges(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw data::InputError(file, 0, fs::exists(file) ? "cannot open file" : "file not found");
  std::ostringstream text;
  text << in.rdbuf();
  const std::vector<data::CsvRecord> records = data::read_csv_records(text.str(), file);
  if (records.empty() || records.front().fields != std::vector<std::string>{"start", "end", "label"})
    throw data::InputError(file, records.empty() ? 0 : records.front().line,
                           "expected the header start,end,label (seconds after the bag's start)");
  std::vector<LabelRange> ranges;
  for (auto record = records.begin() + 1; record != records.end(); ++record) {
    if (record->fields.size() != 3)
      throw data::InputError(file, record->line, "expected 3 fields, got " + std::to_string(record->fields.size()));
    LabelRange range{seconds_in(record->fields[0], file, record->line, "start"),
                     seconds_in(record->fields[1], file, record->line, "end"), record->fields[2], record->line};
    if (range.end <= range.start) throw data::InputError(file, record->line, "end must be after start");
    try {
      data::check_label(range.label);
    } catch (const std::invalid_argument& e) {
      throw data::InputError(file, record->line, e.what());
    }
    ranges.push_back(range);
  }
  if (ranges.empty()) throw data::InputError(file, 0, "no time ranges");
  std::sort(ranges.begin(), ranges.end(), [](const LabelRange& a, const LabelRange& b) { return a.start < b.start; });
  for (std::size_t i = 1; i < ranges.size(); ++i)
    if (ranges[i].start < ranges[i - 1].end)
      throw data::InputError(file, ranges[i].line,
                             "overlaps the range of line " + std::to_string(ranges[i - 1].line));
  return ranges;
}

bool is_bag_frames(const fs::path& folder) {
  return fs::is_regular_file(folder / "manifest.csv") && fs::is_directory(folder / "images");
}
std::vector<std::string> bag_frames_entries(const fs::path&) { return {"manifest.csv", "images"}; }

// The image of a bag message, or an exception naming the bag and the message.
cv::Mat image_of_message(const rosbag::MessageInstance& message, const std::string& where) {
  std::string problem;
  cv::Mat image;
  try {
    if (const auto raw = message.instantiate<sensor_msgs::Image>()) {
      image = image_of(*raw, problem);
    } else if (const auto compressed = message.instantiate<sensor_msgs::CompressedImage>()) {
      image = cv::imdecode(compressed->data, cv::IMREAD_ANYCOLOR);  // 8-bit, gray or BGR, as image_of's
      if (image.empty()) problem = "its " + compressed->format + " data cannot be decoded";
    } else {
      problem = "a " + message.getDataType() + ", not a sensor_msgs/Image or sensor_msgs/CompressedImage";
    }
  } catch (const std::exception& e) {  // a truncated or damaged message
    problem = std::string("cannot be read: ") + e.what();
  }
  if (image.empty()) throw std::runtime_error(where + ": " + problem);
  return image;
}

void write_bag_frames(const BagOptions& o) {
  const std::vector<LabelRange> ranges = read_label_ranges(o.labels);
  rosbag::Bag bag;
  try {
    bag.open(o.bag.string(), rosbag::bagmode::Read);
  } catch (const std::exception& e) {
    throw std::runtime_error(o.bag.string() + ": cannot be read as a rosbag: " + e.what());
  }
  rosbag::View everything(bag);
  rosbag::View frames(bag, rosbag::TopicQuery(o.topic));
  if (frames.size() == 0) {
    std::set<std::string> topics;
    for (const rosbag::ConnectionInfo* connection : everything.getConnections())
      topics.insert(connection->topic + " (" + connection->datatype + ")");
    std::string listed;
    for (const std::string& topic : topics) listed += (listed.empty() ? "" : ", ") + topic;
    throw std::runtime_error(o.bag.string() + ": no messages on " + o.topic + "; its topics: " +
                             (listed.empty() ? "none" : listed));
  }
  const ::ros::Time begin = everything.getBeginTime();

  io::StagedOutput out(o.out, {"a folder of bag frames", true, is_bag_frames, bag_frames_entries}, o.force);
  fs::create_directory(out.path() / "images");
  std::string manifest = io::csv_record({"path", "label", "split", "batch"});
  std::vector<std::size_t> in_range(ranges.size(), 0);
  std::size_t index = 0, outside = 0, test = 0;
  {
    cli::ProgressLine line(o.quiet);
    cli::ItemProgress progress(line, "frames read");
    try {
      for (const rosbag::MessageInstance& message : frames) {
        const std::string where = o.bag.string() + ": message " + std::to_string(index) + " on " + o.topic;
        const double t = (message.getTime() - begin).toSec();
        const auto range = std::find_if(ranges.begin(), ranges.end(),
                                        [&](const LabelRange& r) { return r.start <= t && t < r.end; });
        ++index;
        progress(index, frames.size());
        if (range == ranges.end()) {
          ++outside;
          continue;
        }
        const cv::Mat image = image_of_message(message, where);
        const std::size_t batch = static_cast<std::size_t>(range - ranges.begin());
        const bool is_test = ++in_range[batch] % static_cast<std::size_t>(o.test_every) == 0;
        test += is_test;
        char name[32];
        std::snprintf(name, sizeof name, "images/%06zu.png", index - 1);
        if (!cv::imwrite((out.path() / name).string(), image))
          throw std::runtime_error(where + ": cannot write " + (o.out / name).string());
        manifest += io::csv_record({name, range->label, is_test ? "test" : "train", std::to_string(batch)});
      }
    } catch (const rosbag::BagException& e) {  // a damaged chunk or index, met while reading on
      throw std::runtime_error(o.bag.string() + ": after message " + std::to_string(index) + " on " + o.topic +
                               ": the bag is damaged: " + e.what());
    }
  }
  std::size_t written = 0;
  for (std::size_t i = 0; i < ranges.size(); ++i) {
    if (in_range[i] == 0)
      throw data::InputError(o.labels, ranges[i].line, "no frame of " + o.topic + " falls in this range");
    if (in_range[i] < static_cast<std::size_t>(o.test_every))
      spdlog::warn("{}:{}: {} frame(s), fewer than --test-every {}: none of \"{}\" is for testing",
                   o.labels.string(), ranges[i].line, in_range[i], o.test_every, ranges[i].label);
    written += in_range[i];
  }
  io::write_file_atomically(out.path() / "manifest.csv", manifest);
  out.commit();
  spdlog::info("{}: {} frame(s) of {} written to {} ({} train, {} test, {} batch(es)); {} outside every range",
               o.bag.string(), written, o.topic, (o.out / "manifest.csv").string(), written - test, test,
               ranges.size(), outside);
}

}  // namespace

void add_bag_command(CLI::App& data) {
  auto* command = data.add_subcommand(
      "bag", "write the frames of a rosbag's image topic, labelled by time ranges, as a manifest and images that "
             "`ile run --data.source manifest` learns from (one batch per range, in time order)");
  auto o = std::make_shared<BagOptions>();
  command->add_option("--bag", o->bag, "the rosbag (.bag)")->required();
  command->add_option("--topic", o->topic, "its sensor_msgs/Image or sensor_msgs/CompressedImage topic")->required();
  command->add_option("--labels", o->labels,
                      "CSV with the header start,end,label: seconds after the bag's start (as rosbag info and rqt_bag "
                      "show them, of each message's record time); ranges must not overlap; frames outside them "
                      "are skipped")
      ->required();
  command->add_option("--out", o->out, "folder to write: manifest.csv and images/")->required();
  command->add_option("--test-every", o->test_every, "every Nth frame of a range is a test frame")
      ->check(CLI::Range(2, 1000000))
      ->capture_default_str();
  cli::add_force_flag(*command, o->force);
  command->add_flag("--quiet", o->quiet, "no progress line");
  command->callback([o] { write_bag_frames(*o); });
}

}  // namespace ile::ros
