#include "commands.h"
#include "progress.h"
#include "options.h"

#include "ile/data/core50.h"
#include "ile/data/image_pack.h"
#include "ile/io/output.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <fstream>
#include <iostream>
#include <memory>
#include <set>
#include <sstream>

namespace ile::cli {

namespace {

namespace fs = std::filesystem;

std::string joined(const std::set<int>& values, const std::set<int>& marked = {}) {
  std::ostringstream text;
  for (int v : values) text << (text.tellp() > 0 ? " " : "") << v << (marked.count(v) ? "*" : "");
  return text.str();
}

struct DescribeOptions {
  fs::path filelists;
  std::string scenario = "nicv2_79";
  int run = 0;
  fs::path root;
};

void describe(const DescribeOptions& o) {
  if (!o.root.empty() && !fs::is_directory(o.root))
    throw std::runtime_error("--root " + o.root.string() + ": " +
                             (fs::exists(o.root) ? "is not a folder" : "no such folder") +
                             " (the CORe50 root whose images are counted)");
  const data::Core50Lists lists = data::read_core50_lists(o.filelists, o.scenario, o.run);
  fs::path image_root = o.root;
  if (!o.root.empty() && fs::is_directory(o.root / "core50_128x128")) image_root = o.root / "core50_128x128";
  const auto missing_of = [&](const data::Core50List& list) {
    std::size_t missing = 0;
    for (const data::Core50Line& line : list.lines) missing += fs::exists(image_root / line.path) ? 0 : 1;
    return missing;
  };
  std::ostringstream out;
  out << "CORe50 " << lists.scenario.name << " run " << o.run << ": " << lists.run_dir.string() << "\n\n"
      << "| batch | lines | sessions | labels (* = new) | new |" << (o.root.empty() ? "" : " missing images |") << "\n"
      << "|---:|---:|---|---|---:|" << (o.root.empty() ? "" : "---:|") << "\n";
  std::set<int> seen;
  std::size_t lines = 0;
  for (std::size_t b = 0; b < lists.train_batches.size(); ++b) {
    const data::Core50List& list = lists.train_batches[b];
    std::set<int> labels, sessions, fresh;
    for (const data::Core50Line& line : list.lines) {
      labels.insert(line.label);
      sessions.insert(line.session);
      if (seen.count(line.label) == 0) fresh.insert(line.label);
    }
    seen.insert(labels.begin(), labels.end());
    lines += list.lines.size();
    out << "| " << b << " | " << list.lines.size() << " | " << joined(sessions) << " | " << joined(labels, fresh)
        << " | " << fresh.size() << " |";
    if (!o.root.empty()) out << ' ' << missing_of(list) << " |";
    out << '\n';
  }
  std::set<int> test_sessions, test_labels;
  for (const data::Core50Line& line : lists.test.lines) {
    test_sessions.insert(line.session);
    test_labels.insert(line.label);
  }
  out << "\n" << lists.train_batches.size() << " training batches, " << lines << " training lines, " << seen.size()
      << " labels.\nTest set " << lists.test.file.string() << ": " << lists.test.lines.size() << " lines, sessions "
      << joined(test_sessions) << ", " << test_labels.size() << " labels";
  if (!o.root.empty()) out << ", " << missing_of(lists.test) << " missing images";
  out << ".\n";
  std::cout << out.str();
}

bool is_image_pack(const fs::path& file) {
  try {
    data::ImagePack pack(file);
    return true;
  } catch (const std::exception&) {
    return false;
  }
}

void pack(const fs::path& root, const fs::path& target, bool force, bool quiet) {
  io::StagedOutput out(target, {"an image pack", false, is_image_pack, {}}, force);
  fs::path image_root = root;
  if (fs::is_directory(root / "core50_128x128")) image_root = root / "core50_128x128";
  spdlog::info("packing the images under {} into {}", image_root.string(), target.string());
  const auto start = std::chrono::steady_clock::now();
  std::size_t images = 0;
  {
    ProgressLine line(quiet);
    images = data::write_image_pack(image_root, out.path(), ItemProgress(line, "packed"));
  }
  out.commit();
  const double seconds = seconds_since(start);
  spdlog::info("wrote {} images to {} ({:.1f} MB) in {:.1f} s", images, target.string(), fs::file_size(target) / 1e6,
               seconds);
}

}  // namespace

void add_data_command(CLI::App& app) {
  auto* data_command = app.add_subcommand("data", "inspect and pack benchmark data (the lab adds synth-core50)");
  data_command->require_subcommand(1);

  auto* describe_command = data_command->add_subcommand(
      "describe", "CORe50 filelists as a table: lines, sessions and labels per batch, the test set (no images needed)");
  auto d = std::make_shared<DescribeOptions>();
  describe_command->add_option("--filelists", d->filelists, "the official batches_filelists folder")->required();
  describe_command->add_option("--scenario", d->scenario, "ni, nc, nic, nicv2_79, nicv2_196, nicv2_391 or nicv2_<N>")
      ->capture_default_str();
  describe_command->add_option("--run", d->run, "run number")->check(count_within(0, 1e9))->capture_default_str();
  describe_command->add_option("--root", d->root, "also count missing images under this CORe50 root");
  describe_command->callback([d] { describe(*d); });

  auto* pack_command = data_command->add_subcommand(
      "pack", "decode every image under a folder once into an HDF5 pack that data.pack reads instead");
  auto root = std::make_shared<fs::path>();
  auto out = std::make_shared<fs::path>();
  pack_command->add_option("--root", *root, "image folder (a CORe50 root is packed from its core50_128x128/)")
      ->required();
  pack_command->add_option("--out", *out, "pack file to write, e.g. core50.h5")->required();
  auto force = std::make_shared<bool>(false);
  add_force_flag(*pack_command, *force);
  auto pack_quiet = std::make_shared<bool>(false);
  pack_command->add_flag("--quiet", *pack_quiet, "no progress line");
  pack_command->callback([root, out, force, pack_quiet] { pack(*root, *out, *force, *pack_quiet); });
}

}  // namespace ile::cli
