#pragma once
#include "ile/data/stream.h"

#include <filesystem>
#include <memory>
#include <string>
#include <vector>

// The MHRI benchmark (thesis Ch. 7-8): object patches of 22 classes shown by 10 users, evaluated by
// leave-one-user-out.
namespace ile::data {

// Samples of several groups (users) before a protocol splits them; Sample::group indexes group_names.
struct GroupedSamples {
  std::vector<Sample> samples;
  std::vector<std::string> label_names;
  std::vector<std::string> group_names;
  std::string source;  // where they were read from, for logs
};

// Reads root/<user>/<label>/<image> (.png, .jpg, .jpeg, .bmp); users, labels and files in natural order
// ("user2" before "user10"). With `pack` (written by write_image_pack from `root`) the tree is the pack's.
GroupedSamples mhri_tree(const std::filesystem::path& root, const std::shared_ptr<const ImagePack>& pack = nullptr);

// Every sample of `stream` (training batches and test set) by its group; each must have one.
GroupedSamples pool_by_group(const Stream& stream);

// Protocol mhri: fold g tests on group g and learns the other groups, one training batch per group in
// group order. One stream per group, in group order.
std::vector<Stream> leave_one_group_out(const GroupedSamples& pooled);

}  // namespace ile::data
