#pragma once
#include "ile/data/stream.h"

#include <cstddef>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

// CORe50 (Lomonaco & Maltoni 2017) from its official batch filelists: scenarios NI, NC, NIC (v1) and
// NICv2-79/196/391 (and any NIC_v2_<N> folder), runs run0..run9.
namespace ile::data {

// Test sessions of every CORe50 scenario.
inline constexpr int kCore50TestSessions[] = {3, 7, 10};

struct Core50Scenario {
  std::string name;    // ni, nc, nic, nicv2_79, ...
  std::string folder;  // NI_inc, NC_inc, NIC_inc, NIC_v2_79, ...
  std::size_t batches = 0;
  bool remapped_labels = false;  // NC lists renumber the objects per run, so labels need not be object - 1
};

// ni, nc, nic, nicv2_79, nicv2_196, nicv2_391, or nicv2_<N> for another NICv2 cut (e.g. synthetic data).
Core50Scenario core50_scenario(const std::string& name);
const std::vector<std::string>& core50_scenario_names();

// One filelist line: `s1/o1/C_01_01_000.png 0`.
struct Core50Line {
  std::string path;  // relative to core50_128x128/
  int label = -1;    // as written in the list
  int session = 0;   // from the path
  int object = 0;    // from the path, 1-50
  std::size_t line = 0;
};

struct Core50List {
  std::filesystem::path file;
  std::vector<Core50Line> lines;
};

struct Core50Lists {
  Core50Scenario scenario;
  std::filesystem::path run_dir;
  std::vector<Core50List> train_batches;
  Core50List test;
};

// Reads one filelist; see read_core50_lists for what it checks.
Core50List read_core50_list(const std::filesystem::path& file, bool remapped_labels = false);

// Reads a run's lists without touching images. `filelists` is the official batches_filelists folder, a
// folder that contains it, or one that holds the scenario folders directly; the run folder is run<N> or
// Run<N>; test_filelist.txt is taken from the run folder, else the scenario folder, else `filelists`.
// LF or CRLF. A malformed line, a path whose folders and file name disagree, or (except for NC) a label
// other than the path's object - 1 throws InputError with file and line; so do missing or extra batches.
Core50Lists read_core50_lists(const std::filesystem::path& filelists, const std::string& scenario, int run);

struct Core50Config {
  std::filesystem::path root;       // contains core50_128x128/ or is it
  std::filesystem::path filelists;  // see read_core50_lists
  std::string scenario = "nicv2_79";
  int run = 0;
  std::string label_level = "object";  // object (0-49, as listed) or category (0-9, from the path's object)
  bool allow_missing = false;          // skip missing images with a counted warning instead of failing
  std::filesystem::path class_names;   // empty: core50_class_names.txt next to the lists or the images
  std::shared_ptr<const ImagePack> pack;  // read images from this pack of core50_128x128/ instead of files
};

// The CORe50 object category of an object id 1-50: o1-5 plug adapters, ..., o46-50 remote controls.
inline int core50_category(int object) { return (object - 1) / 5; }

// The run as a stream: one training batch per train filelist, the shared test list as test set. Every
// image is checked to exist (in the pack, when given) up front. `skipped_missing`, when given, receives the
// number of lines skipped under allow_missing.
Stream core50_stream(const Core50Config& config, std::size_t* skipped_missing = nullptr);

}  // namespace ile::data
