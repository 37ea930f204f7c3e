// `ile data bag` on bags this test records with librosbag: a teaching annotated by time ranges becomes a manifest
// `ile run` learns from; bad labels files, topics, messages and bags fail naming the file, line or message.
#include "cli/ile_command.h"
#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <rosbag/bag.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <std_msgs/String.h>

#include <fstream>

namespace {

namespace fs = std::filesystem;
using ile::testing::read_text;
using ile::testing::run_ile;

// Object `kind` as a camera frame: a checkerboard, stripes, or a disc, with frame-to-frame variation.
cv::Mat object(int kind, int frame) {
  cv::Mat image(120, 160, CV_8UC3, cv::Scalar(0, 0, 0));
  for (int y = 0; y < image.rows; ++y)
    for (int x = 0; x < image.cols; ++x) {
      const bool on = kind == 0   ? ((x / 20 + y / 20) % 2 == 0)
                      : kind == 1 ? (x / 10) % 2 == 0
                                  : (x - 80) * (x - 80) + (y - 60) * (y - 60) < 40 * 40;
      const auto level = static_cast<unsigned char>(on ? 230 - frame : 20 + frame);
      image.at<cv::Vec3b>(y, x) = cv::Vec3b(level, level, level);
    }
  return image;
}

sensor_msgs::Image message_of(const cv::Mat& image) {
  sensor_msgs::Image m;
  m.width = static_cast<std::uint32_t>(image.cols);
  m.height = static_cast<std::uint32_t>(image.rows);
  m.encoding = "bgr8";
  m.step = static_cast<std::uint32_t>(image.cols * 3);
  m.data.assign(image.data, image.data + image.total() * 3);
  return m;
}

class DataBag : public ::testing::Test {
 protected:
  // Three objects of 10 frames each at 10 Hz from t = 100 s (the bag's start), then 5 frames of none; a chatter
  // topic beside them. `compressed`: the frames as PNG sensor_msgs/CompressedImage.
  fs::path record(bool compressed = false) {
    const fs::path file = dir_.path() / (compressed ? "compressed.bag" : "teaching.bag");
    rosbag::Bag bag(file.string(), rosbag::bagmode::Write);
    std_msgs::String chatter;
    chatter.data = "hello";
    bag.write("/chatter", ros::Time(100.0), chatter);
    for (int i = 0; i < 35; ++i) {
      const cv::Mat image = object(i < 30 ? i / 10 : 1, i % 10);
      const ros::Time t(100.0 + 0.1 * i + 0.05);
      if (compressed) {
        sensor_msgs::CompressedImage m;
        m.format = "png";
        cv::imencode(".png", image, m.data);
        bag.write("/camera/image", t, m);
      } else {
        bag.write("/camera/image", t, message_of(image));
      }
    }
    bag.close();
    return file;
  }
  fs::path labels(const std::string& text) {
    const fs::path file = dir_.path() / "labels.csv";
    std::ofstream(file) << text;
    return file;
  }
  ile::testing::Command bag(const fs::path& bag_file, const std::string& topic, const fs::path& labels_file,
                            const std::string& extra = "") {
    return run_ile("data bag --quiet --bag " + bag_file.string() + " --topic " + topic + " --labels " +
                   labels_file.string() + " --out " + (dir_.path() / "frames").string() + extra);
  }
  ile::TempDir dir_{"ile-test-data-bag"};
};

const std::string kLabels = "start,end,label\n0,1,checkerboard\n1,2,stripes\n2,3,disc\n";

TEST_F(DataBag, ATeachingAnnotatedByTimeRangesBecomesAManifestThatIleRunLearns) {
  const auto written = bag(record(), "/camera/image", labels(kLabels));
  ASSERT_EQ(written.status, 0) << written.output;
  EXPECT_NE(written.output.find("30 frame(s) of /camera/image written"), std::string::npos) << written.output;
  EXPECT_NE(written.output.find("(24 train, 6 test, 3 batch(es)); 5 outside every range"), std::string::npos)
      << written.output;  // the 5 last frames; the chatter message is on another topic
  const std::string manifest = read_text(dir_.path() / "frames" / "manifest.csv");
  EXPECT_EQ(manifest.substr(0, manifest.find('\n') + 1), "path,label,split,batch\r\n");
  EXPECT_NE(manifest.find("images/000000.png,checkerboard,train,0\r\n"), std::string::npos) << manifest;
  EXPECT_NE(manifest.find("images/000004.png,checkerboard,test,0\r\n"), std::string::npos) << manifest;
  EXPECT_NE(manifest.find("images/000029.png,disc,test,2\r\n"), std::string::npos) << manifest;
  EXPECT_EQ(manifest.find("images/000030.png"), std::string::npos) << manifest;
  const cv::Mat first = cv::imread((dir_.path() / "frames" / "images" / "000000.png").string(), cv::IMREAD_UNCHANGED);
  const cv::Mat expected = object(0, 0);
  ASSERT_EQ(first.size(), expected.size());
  EXPECT_EQ(cv::norm(first, expected, cv::NORM_INF), 0);

  const fs::path run = dir_.path() / "run";
  const auto learned = run_ile("run --data.source manifest --data.manifest " +
                               (dir_.path() / "frames" / "manifest.csv").string() +
                               " --descriptor.kind raw --descriptor.size 16 --learner.variant inc --output.dir " +
                               run.string());
  ASSERT_EQ(learned.status, 0) << learned.output;
  const nlohmann::json results = ile::testing::read_json(run / "results.json");
  ASSERT_EQ(results["steps"].size(), 3u) << results.dump();
  EXPECT_EQ(results["steps"].back()["accuracy"], 1.0) << results.dump();
}

TEST_F(DataBag, CompressedImagesAreReadToo) {
  const auto written = bag(record(true), "/camera/image", labels(kLabels));
  ASSERT_EQ(written.status, 0) << written.output;
  const cv::Mat first = cv::imread((dir_.path() / "frames" / "images" / "000000.png").string(), cv::IMREAD_UNCHANGED);
  EXPECT_EQ(cv::norm(first, object(0, 0), cv::NORM_INF), 0);
}

TEST_F(DataBag, BadInputFailsNamingTheFileLineOrMessageAndWritesNothing) {
  const fs::path recorded = record();
  const fs::path out = dir_.path() / "frames";
  struct Case {
    std::string labels;
    std::string expected;
  };
  for (const Case& c : std::vector<Case>{
           {"begin,end,label\n0,1,a\n", "labels.csv:1: expected the header start,end,label"},
           {"start,end,label\n0,1,a\n1,x,b\n", "labels.csv:3: end must be a number of seconds"},
           {"start,end,label\n0,1,a\n2,1,b\n", "labels.csv:3: end must be after start"},
           {"start,end,label\n0,2,a\n1,3,b\n", "labels.csv:3: overlaps the range of line 2"},
           {"start,end,label\n0,1,unknown\n", "labels.csv:2: the label \"unknown\" is reserved"},
           {"start,end,label\n0,1,a\n50,60,b\n", "labels.csv:3: no frame of /camera/image falls in this range"},
           {"start,end,label\n", "labels.csv: no time ranges"}}) {
    const auto failed = bag(recorded, "/camera/image", labels(c.labels));
    EXPECT_EQ(failed.status, 1) << c.labels;
    EXPECT_NE(failed.output.find(c.expected), std::string::npos) << c.labels << "\n" << failed.output;
    EXPECT_FALSE(fs::exists(out)) << c.labels;
  }

  const auto no_topic = bag(recorded, "/nothing", labels(kLabels));
  EXPECT_EQ(no_topic.status, 1);
  EXPECT_NE(no_topic.output.find("no messages on /nothing; its topics: /camera/image (sensor_msgs/Image), /chatter "
                                 "(std_msgs/String)"),
            std::string::npos)
      << no_topic.output;
  const auto not_images = bag(recorded, "/chatter", labels("start,end,label\n0,1,a\n"));
  EXPECT_EQ(not_images.status, 1);
  EXPECT_NE(not_images.output.find("teaching.bag: message 0 on /chatter: a std_msgs/String, not a sensor_msgs/Image"),
            std::string::npos)
      << not_images.output;

  // A frame whose data does not fit its size, as message 3.
  const fs::path bad_frame = dir_.path() / "bad-frame.bag";
  {
    rosbag::Bag bag(bad_frame.string(), rosbag::bagmode::Write);
    for (int i = 0; i < 5; ++i) {
      sensor_msgs::Image m = message_of(object(0, i));
      if (i == 3) m.data.resize(100);
      bag.write("/camera/image", ros::Time(10.0 + 0.1 * i), m);
    }
  }
  const auto failed_frame = bag(bad_frame, "/camera/image", labels("start,end,label\n0,1,a\n"));
  EXPECT_EQ(failed_frame.status, 1);
  EXPECT_NE(failed_frame.output.find("bad-frame.bag: message 3 on /camera/image: the image's step (480) and data "
                                     "(100 bytes) do not fit 160x120 bgr8"),
            std::string::npos)
      << failed_frame.output;
  EXPECT_FALSE(fs::exists(out));

  // A truncated bag, and a file that is no bag at all.
  const fs::path truncated = dir_.path() / "truncated.bag";
  fs::copy_file(recorded, truncated);
  fs::resize_file(truncated, fs::file_size(truncated) / 2);
  const auto failed_truncated = bag(truncated, "/camera/image", labels(kLabels));
  EXPECT_EQ(failed_truncated.status, 1);
  EXPECT_NE(failed_truncated.output.find("truncated.bag"), std::string::npos) << failed_truncated.output;
  const fs::path text = dir_.path() / "text.bag";
  std::ofstream(text) << "not a bag\n";
  const auto failed_text = bag(text, "/camera/image", labels(kLabels));
  EXPECT_EQ(failed_text.status, 1);
  EXPECT_NE(failed_text.output.find("text.bag: cannot be read as a rosbag"), std::string::npos) << failed_text.output;
  EXPECT_FALSE(fs::exists(out));
}

}  // namespace
