#include "ile/data/error.h"
#include "ile/data/image_pack.h"
#include "ile/data/manifest.h"
#include "ile/data/mhri.h"

#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <fstream>
#include <string>

namespace ile::data {
namespace {

namespace fs = std::filesystem;
using ile::TempDir;

// root/<user>/<label>/<n>.png for users user1, user2, user10 (natural order puts user10 last) and labels
// bottle and cup; user10 shows only the cup.
class MhriTree : public ::testing::Test {
 protected:
  MhriTree() {
    add("user1", "bottle", 2);
    add("user1", "cup", 1);
    add("user2", "cup", 2);
    add("user2", "bottle", 1);
    add("user10", "cup", 3);
  }
  void add(const std::string& user, const std::string& label, int count) {
    const fs::path folder = dir_.path() / user / label;
    fs::create_directories(folder);
    for (int i = 0; i < count; ++i)
      cv::imwrite((folder / (std::to_string(i) + ".png")).string(), cv::Mat(6, 6, CV_8UC3, cv::Scalar(i, 10, 20)));
  }
  const fs::path& root() const { return dir_.path(); }

  TempDir dir_{"ile-test-mhri"};
};

TEST_F(MhriTree, UsersAndLabelsInNaturalOrder) {
  const GroupedSamples pooled = mhri_tree(root());
  EXPECT_EQ(pooled.group_names, (std::vector<std::string>{"user1", "user2", "user10"}));
  EXPECT_EQ(pooled.label_names, (std::vector<std::string>{"bottle", "cup"}));
  ASSERT_EQ(pooled.samples.size(), 9u);
  EXPECT_EQ(pooled.samples.front().group, 0);
  EXPECT_EQ(pooled.samples.front().label, 0);
  EXPECT_EQ(pooled.samples.back().group, 2);
  EXPECT_EQ(pooled.samples.back().label, 1);
}

TEST_F(MhriTree, LeaveOneUserOutHoldsOutEachUserAndLearnsTheOthersInOrder) {
  const std::vector<Stream> folds = leave_one_group_out(mhri_tree(root()));
  ASSERT_EQ(folds.size(), 3u);
  const std::size_t test_sizes[] = {3, 3, 3};
  for (std::size_t f = 0; f < folds.size(); ++f) {
    const Stream& fold = folds[f];
    EXPECT_EQ(fold.test.size(), test_sizes[f]);
    for (const Sample& sample : fold.test) EXPECT_EQ(sample.group, static_cast<int>(f));
    ASSERT_EQ(fold.train_batches.size(), 2u);  // one batch per other user
    int previous = -1;
    for (const Batch& batch : fold.train_batches) {
      const int user = batch.front().group;
      EXPECT_NE(user, static_cast<int>(f));
      EXPECT_GT(user, previous);  // users in order
      previous = user;
      for (const Sample& sample : batch) EXPECT_EQ(sample.group, user);
    }
    EXPECT_EQ(fold.label_names, (std::vector<std::string>{"bottle", "cup"}));
  }
  EXPECT_NE(folds[2].description.find("test user user10"), std::string::npos) << folds[2].description;
}

TEST_F(MhriTree, PackHoldsTheSameTree) {
  const fs::path pack_file = dir_.path().parent_path() / (dir_.path().filename().string() + ".h5");
  write_image_pack(root(), pack_file);
  const auto pack = std::make_shared<const ImagePack>(pack_file);
  const GroupedSamples from_pack = mhri_tree(root(), pack);
  const GroupedSamples from_files = mhri_tree(root());
  ASSERT_EQ(from_pack.samples.size(), from_files.samples.size());
  for (std::size_t i = 0; i < from_pack.samples.size(); ++i) {
    EXPECT_EQ(from_pack.samples[i].label, from_files.samples[i].label);
    EXPECT_EQ(from_pack.samples[i].group, from_files.samples[i].group);
    EXPECT_EQ(cv::norm(load_image(from_pack.samples[i]), load_image(from_files.samples[i]), cv::NORM_INF), 0.0);
  }
  fs::remove(pack_file);
}

TEST_F(MhriTree, ImagesOutsideUserLabelFoldersAndEmptyTreesAreErrors) {
  cv::imwrite((root() / "user1" / "stray.png").string(), cv::Mat(4, 4, CV_8UC1, cv::Scalar(0)));
  EXPECT_THROW(mhri_tree(root()), InputError);
  TempDir empty{"ile-test-mhri-empty"};
  EXPECT_THROW(mhri_tree(empty.path()), InputError);
  EXPECT_THROW(mhri_tree(root() / "absent"), InputError);
}

TEST_F(MhriTree, ManifestGroupsBecomeFoldsAndUngroupedRowsAreErrors) {
  std::ofstream(root() / "manifest.csv") << "path,label,split,batch,group\n"
                                            "user1/cup/0.png,cup,train,0,alice\n"
                                            "user2/cup/0.png,cup,train,0,bob\n"
                                            "user2/bottle/0.png,bottle,test,,bob\n";
  const std::vector<Stream> folds = leave_one_group_out(pool_by_group(manifest_stream(root() / "manifest.csv")));
  ASSERT_EQ(folds.size(), 2u);
  EXPECT_EQ(folds[0].test.size(), 1u);  // alice
  EXPECT_EQ(folds[1].test.size(), 2u);  // bob
  EXPECT_EQ(folds[1].train_batches.size(), 1u);

  std::ofstream(root() / "manifest.csv") << "path,label,split,batch,group\n"
                                            "user1/cup/0.png,cup,train,0,alice\n"
                                            "user2/cup/0.png,cup,test,,\n";
  EXPECT_THROW(pool_by_group(manifest_stream(root() / "manifest.csv")), InputError);
}

TEST(LeaveOneGroupOut, NeedsTwoGroups) {
  GroupedSamples pooled;
  pooled.group_names = {"only"};
  pooled.label_names = {"a"};
  Sample sample;
  sample.group = 0;
  sample.label = 0;
  pooled.samples = {sample};
  EXPECT_THROW(leave_one_group_out(pooled), InputError);
}

}  // namespace
}  // namespace ile::data
