// ile-ros against a real ROS master of its own on 127.0.0.1 (a free port): recognitions of published frames,
// teaching from the last frames, classify as `ile classify`, save and restart, bad input, a kill during teach,
// the ~retrain action.
#include "cli/ile_command.h"
#include "ile/dist/world.h"
#include "support.h"
#include "ile/data/temp_dir.h"

#include <actionlib/client/simple_action_client.h>
#include <gtest/gtest.h>
#include <ile_msgs/Classify.h>
#include <ile_msgs/RetrainAction.h>
#include <ile_msgs/Recognition.h>
#include <ile_msgs/Teach.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <ros/ros.h>
#include <std_srvs/Trigger.h>

#include <signal.h>

#include <atomic>
#include <memory>
#include <chrono>
#include <mutex>
#include <set>
#include <regex>
#include <thread>

namespace {

namespace fs = std::filesystem;
using ile::testing::run_ile;
using namespace std::chrono_literals;

int wait_for(pid_t pid) {
  int status = 0;
  waitpid(pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

std::string ros_binary() {
  const char* binary = std::getenv("ILE_ROS_BINARY");
  if (binary == nullptr) throw std::runtime_error("ILE_ROS_BINARY is not set: run through ctest");
  return binary;
}

// The master, this process's client node, and a bundle (raw 16 px descriptor over 10 Fashion-MNIST classes).
class RosWorld : public ::testing::Environment {
 public:
  static RosWorld* instance;
  ile::TempDir dir{"ile-test-ros"};
  fs::path bundle;
  pid_t master = -1;
  std::unique_ptr<ros::AsyncSpinner> spinner;  // made after ros::init, which makes the queue it spins

  void SetUp() override {
    // First what may throw (no ILE_BINARY outside ctest): the master started below is stopped by TearDown only.
    std::string failure;
    bundle = ile::testing::make_raw_bundle(dir.path(), 20, failure);
    ASSERT_EQ(failure, "");

    const int port = ile::dist::free_port();
    const std::string uri = "http://127.0.0.1:" + std::to_string(port);
    setenv("ROS_MASTER_URI", uri.c_str(), 1);
    setenv("ROS_IP", "127.0.0.1", 1);
    setenv("ROS_HOME", dir.path().c_str(), 1);
    master = ile::testing::start_program({"rosmaster", "--core", "-p", std::to_string(port)}, dir.path() / "master.log");
    int argc = 1;
    char name[] = "test-ros-node";
    char* argv[] = {name, nullptr};
    ros::init(argc, argv, "ile_test_client", ros::init_options::NoSigintHandler);
    for (int i = 0; i < 100 && !ros::master::check(); ++i) std::this_thread::sleep_for(100ms);
    ASSERT_TRUE(ros::master::check()) << "no ROS master at " << uri;
    ros::start();
    spinner = std::make_unique<ros::AsyncSpinner>(1);
    spinner->start();  // the subscribers' callbacks
  }

  void TearDown() override {
    if (spinner) spinner->stop();
    ros::shutdown();
    if (master > 0) {
      kill(master, SIGTERM);
      wait_for(master);
    }
  }
};
RosWorld* RosWorld::instance = static_cast<RosWorld*>(::testing::AddGlobalTestEnvironment(new RosWorld));

// A camera frame of an object unlike any garment: a checkerboard, shifted by `phase` pixels of noise.
cv::Mat checkerboard(int phase) {
  cv::Mat image(480, 640, CV_8UC3);
  for (int y = 0; y < image.rows; ++y)
    for (int x = 0; x < image.cols; ++x)
      image.at<cv::Vec3b>(y, x) = ((x / 80 + y / 80) % 2) ? cv::Vec3b(250 - phase, 240, 230) : cv::Vec3b(phase, 10, 20);
  return image;
}

sensor_msgs::Image message_of(const cv::Mat& image, std::uint32_t stamp_sec = 0) {
  sensor_msgs::Image m;
  m.header.stamp = ros::Time(stamp_sec, 250);
  m.header.frame_id = "camera";
  m.width = static_cast<std::uint32_t>(image.cols);
  m.height = static_cast<std::uint32_t>(image.rows);
  m.encoding = image.channels() == 1 ? "mono8" : "bgr8";
  m.step = static_cast<std::uint32_t>(image.cols * image.channels());
  m.data.assign(image.data, image.data + image.total() * image.elemSize());
  return m;
}

// One ile-ros process, named `name`, on `bundle`, its frames on /<name>/camera.
class NodeProcess {
 public:
  NodeProcess(const std::string& name, const fs::path& bundle, const std::vector<std::string>& parameters = {})
      : name_(name), log_(RosWorld::instance->dir.path() / (name + ".log")) {
    std::vector<std::string> words{ros_binary(), "__name:=" + name, "_bundle:=" + bundle.string(), "_threads:=1",
                                   "image:=/" + name + "/camera"};
    words.insert(words.end(), parameters.begin(), parameters.end());
    pid_ = ile::testing::start_program(words, log_);
  }
  ~NodeProcess() { stop(SIGINT); }

  bool ready() {
    return ros::service::waitForService("/" + name_ + "/save", ros::Duration(30)) &&
           ros::service::waitForService("/" + name_ + "/classify", ros::Duration(5));
  }
  // Sends `signal`, then SIGKILL after 10 s if the node has not ended.
  int stop(int signal) {
    if (pid_ < 0) return status_;
    kill(pid_, signal);
    int status = 0;
    pid_t ended = 0;
    for (int i = 0; i < 200 && (ended = waitpid(pid_, &status, WNOHANG)) == 0; ++i) std::this_thread::sleep_for(50ms);
    if (ended == 0) {
      kill(pid_, SIGKILL);
      waitpid(pid_, &status, 0);
    }
    status_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    pid_ = -1;
    return status_;
  }
  int wait() {
    if (pid_ >= 0) status_ = wait_for(pid_), pid_ = -1;
    return status_;
  }
  std::string log() const { return ile::testing::read_text(log_); }
  std::string service(const std::string& s) const { return "/" + name_ + "/" + s; }
  std::string topic(const std::string& t) const { return "/" + name_ + "/" + t; }

 private:
  std::string name_;
  fs::path log_;
  pid_t pid_ = -1;
  int status_ = -1;
};

// What the node publishes on ~recognition.
class Recognitions {
 public:
  explicit Recognitions(const NodeProcess& node) {
    subscriber_ = handle_.subscribe<ile_msgs::Recognition>(node.topic("recognition"), 100,
                                                           [this](const ile_msgs::RecognitionConstPtr& m) {
                                                             std::lock_guard<std::mutex> lock(mutex_);
                                                             got_.push_back(*m);
                                                           });
  }
  bool connected() {
    for (int i = 0; i < 100 && subscriber_.getNumPublishers() == 0; ++i) std::this_thread::sleep_for(50ms);
    return subscriber_.getNumPublishers() > 0;
  }
  // Waits until `count` recognitions arrived (at most 20 s); returns them all.
  std::vector<ile_msgs::Recognition> at_least(std::size_t count) {
    for (int i = 0; i < 400; ++i) {
      {
        std::lock_guard<std::mutex> lock(mutex_);
        if (got_.size() >= count) return got_;
      }
      std::this_thread::sleep_for(50ms);
    }
    std::lock_guard<std::mutex> lock(mutex_);
    return got_;
  }

 private:
  ros::NodeHandle handle_;
  std::mutex mutex_;
  std::vector<ile_msgs::Recognition> got_;
  ros::Subscriber subscriber_;
};

class Camera {
 public:
  explicit Camera(const NodeProcess& node) : publisher_(handle_.advertise<sensor_msgs::Image>(node.topic("camera"), 10)) {
    for (int i = 0; i < 100 && publisher_.getNumSubscribers() == 0; ++i) std::this_thread::sleep_for(50ms);
  }
  bool connected() const { return publisher_.getNumSubscribers() > 0; }
  // Publishes `image` stamped `stamp_sec`, then leaves the node time to recognise it.
  void show(const cv::Mat& image, std::uint32_t stamp_sec) {
    publisher_.publish(message_of(image, stamp_sec));
    std::this_thread::sleep_for(120ms);
  }
  void show(const sensor_msgs::Image& message) {
    publisher_.publish(message);
    std::this_thread::sleep_for(120ms);
  }

 private:
  ros::NodeHandle handle_;
  ros::Publisher publisher_;
};

ile_msgs::Teach::Response teach(const NodeProcess& node, ile_msgs::Teach::Request request) {
  ile_msgs::Teach call;
  call.request = std::move(request);
  EXPECT_TRUE(ros::service::call(node.service("teach"), call)) << "the teach service failed";
  return call.response;
}

fs::path own_bundle(const std::string& name) {
  const fs::path copy = RosWorld::instance->dir.path() / ("bundle-" + name);
  fs::remove_all(copy);
  fs::copy(RosWorld::instance->bundle, copy);
  return copy;
}

std::vector<std::string> bundle_labels() {
  return {"T-shirt/top", "Trouser", "Pullover", "Dress", "Coat", "Sandal", "Shirt", "Sneaker", "Bag", "Ankle boot"};
}

TEST(RosNode, RecognisesFramesWithTheirStampsLearnsFromItsLastFramesAndKeepsWhatItSaved) {
  const fs::path bundle = own_bundle("learns");
  std::uint32_t stamp = 1000;
  {
    NodeProcess node("ile_learns", bundle, {"_autosave:=false"});
    ASSERT_TRUE(node.ready()) << node.log();
    Recognitions recognitions(node);
    ASSERT_TRUE(recognitions.connected()) << node.log();
    Camera camera(node);
    ASSERT_TRUE(camera.connected()) << node.log();

    // Each frame after the previous one's recognition: none is replaced by a newer one, however slow the machine.
    const std::vector<cv::Mat> images = ile::testing::small_fashion_mnist_test_images();
    for (std::size_t i = 0; i < 5; ++i) {
      camera.show(images[i * 10], stamp++);
      recognitions.at_least(i + 1);
    }
    const auto garments_seen = recognitions.at_least(5);
    ASSERT_GE(garments_seen.size(), 5u) << node.log();
    const std::vector<std::string> labels = bundle_labels();
    for (std::size_t i = 0; i < garments_seen.size(); ++i) {
      const ile_msgs::Recognition& r = garments_seen[i];
      EXPECT_EQ(r.header.stamp, ros::Time(1000 + static_cast<std::uint32_t>(i), 250)) << i;
      EXPECT_EQ(r.header.frame_id, "camera");
      EXPECT_NE(std::find(labels.begin(), labels.end(), r.label), labels.end()) << r.label;
      ASSERT_FALSE(r.top_labels.empty());
      EXPECT_EQ(r.top_labels.front(), r.label);
      EXPECT_EQ(r.top_labels.size(), r.top_scores.size());
      EXPECT_FLOAT_EQ(r.top_scores.front(), r.confidence);
      EXPECT_EQ(r.model_version, 0u);
    }

    // Shown a checkerboard, then told its name by `last_frames`: its next frames come out under that name.
    for (std::size_t i = 0; i < 5; ++i) {
      camera.show(checkerboard(static_cast<int>(i)), stamp++);
      recognitions.at_least(6 + i);
    }
    ile_msgs::Teach::Request request;
    request.label = "checkerboard";
    request.last_frames = 5;
    const auto taught = teach(node, request);
    ASSERT_TRUE(taught.success) << taught.message << "\n" << node.log();
    EXPECT_EQ(taught.labels, 11u);
    const std::size_t before = recognitions.at_least(10).size();
    for (std::size_t i = 0; i < 3; ++i) {
      camera.show(checkerboard(10 + static_cast<int>(i)), stamp++);
      recognitions.at_least(before + i + 1);
    }
    const auto after = recognitions.at_least(before + 3);
    ASSERT_GE(after.size(), before + 3) << node.log();
    for (std::size_t i = before; i < after.size(); ++i) EXPECT_EQ(after[i].label, "checkerboard") << i;

    std_srvs::Trigger save;
    ASSERT_TRUE(ros::service::call(node.service("save"), save));
    EXPECT_TRUE(save.response.success) << save.response.message;
  }
  // A node restarted on the saved bundle knows the label.
  NodeProcess restarted("ile_learns", bundle);
  ASSERT_TRUE(restarted.ready()) << restarted.log();
  ile_msgs::Classify classify;
  classify.request.image = message_of(checkerboard(20), 7);
  ASSERT_TRUE(ros::service::call(restarted.service("classify"), classify)) << restarted.log();
  EXPECT_EQ(classify.response.recognition.label, "checkerboard");
  EXPECT_EQ(classify.response.recognition.header.stamp, ros::Time(7, 250));
}

TEST(RosNode, ClassifyAnswersWhatIleClassifyPrints) {
  NodeProcess node("ile_classify", RosWorld::instance->bundle);
  ASSERT_TRUE(node.ready()) << node.log();
  const std::vector<cv::Mat> images = ile::testing::small_fashion_mnist_test_images();
  for (std::size_t i = 0; i < images.size(); i += 17) {
    const fs::path file = RosWorld::instance->dir.path() / ("garment-" + std::to_string(i) + ".png");
    cv::imwrite(file.string(), images[i]);
    const auto printed = run_ile("classify --threads 1 --bundle " + RosWorld::instance->bundle.string() + " " +
                                 file.string(), "", "/dev/null");
    ASSERT_EQ(printed.status, 0) << printed.output;
    const std::string row = printed.output.substr(printed.output.find('\n') + 1);
    ile_msgs::Classify classify;
    classify.request.image = message_of(images[i]);
    ASSERT_TRUE(ros::service::call(node.service("classify"), classify)) << node.log();
    const ile_msgs::Recognition& r = classify.response.recognition;
    char expected[256];
    std::snprintf(expected, sizeof expected, "%s,%s,%.3f,%.6f\r\n", file.c_str(), r.label.c_str(), r.confidence,
                  r.distance);
    EXPECT_EQ(row, expected) << "image " << i;
  }
}

TEST(RosNode, RefusesBadInputAndKeepsRunning) {
  NodeProcess node("ile_refuses", own_bundle("refuses"));
  ASSERT_TRUE(node.ready()) << node.log();
  const cv::Mat good = checkerboard(0);

  // Encodings cv_bridge cannot turn into bgr8 or mono8, unknown ones, empty images, data that does not fit.
  std::vector<std::pair<std::string, sensor_msgs::Image>> bad;
  sensor_msgs::Image depth = message_of(cv::Mat(4, 4, CV_8UC1, cv::Scalar(1)));
  depth.encoding = "32FC1";
  depth.step = 16;
  depth.data.assign(64, 0);
  bad.emplace_back("32FC1", depth);
  sensor_msgs::Image unknown = message_of(good);
  unknown.encoding = "jpeg-ish";
  bad.emplace_back("unknown encoding", unknown);
  sensor_msgs::Image empty = message_of(good);
  empty.width = empty.height = 0;
  empty.data.clear();
  bad.emplace_back("empty", empty);
  sensor_msgs::Image short_data = message_of(good);
  short_data.data.resize(short_data.data.size() / 2);
  bad.emplace_back("short data", short_data);
  sensor_msgs::Image huge = message_of(cv::Mat(2, 2, CV_8UC3));
  huge.width = huge.height = 100000;
  bad.emplace_back("claimed size", huge);

  Camera camera(node);
  for (const auto& [what, message] : bad) {
    ile_msgs::Classify classify;
    classify.request.image = message;
    EXPECT_FALSE(ros::service::call(node.service("classify"), classify)) << what;
    ile_msgs::Teach::Request request;
    request.label = "thing";
    request.views = {message};
    const auto refused = teach(node, request);
    EXPECT_FALSE(refused.success) << what;
    EXPECT_FALSE(refused.message.empty()) << what;
    EXPECT_EQ(refused.labels, 10u) << what;  // the memory's, untouched
    EXPECT_GT(refused.clusters, 0u) << what;
    camera.show(message);  // a bad frame on the topic is refused too
  }
  for (const std::string& label : {std::string(), std::string("  "), std::string("a\nb"), std::string("unknown")}) {
    ile_msgs::Teach::Request request;
    request.label = label;
    request.views = {message_of(good)};
    const auto refused = teach(node, request);
    EXPECT_FALSE(refused.success) << "label \"" << label << "\"";
    EXPECT_NE(refused.message.find("label"), std::string::npos) << refused.message;
    EXPECT_EQ(refused.labels, 10u);  // nothing taught
  }
  ile_msgs::Teach::Request too_many;
  too_many.label = "thing";
  too_many.last_frames = 1000;
  const auto refused = teach(node, too_many);
  EXPECT_FALSE(refused.success);
  EXPECT_NE(refused.message.find("kept"), std::string::npos) << refused.message;

  // Still alive, and still answering.
  ile_msgs::Classify classify;
  classify.request.image = message_of(good);
  EXPECT_TRUE(ros::service::call(node.service("classify"), classify)) << node.log();
  EXPECT_EQ(node.stop(SIGINT), 0) << node.log();
  EXPECT_NE(node.log().find("frame refused"), std::string::npos) << node.log();
  EXPECT_NE(node.log().find(" frames received, "), std::string::npos) << node.log();  // its summary as it ends
  std::smatch refused_frames;
  const std::string log = node.log();
  ASSERT_TRUE(std::regex_search(log, refused_frames, std::regex(R"(([0-9]+) refused \(not an image it takes\))")))
      << log;
  EXPECT_GT(std::stoi(refused_frames[1]), 0) << log;
}

// roscpp's param() would quietly give the default for a value of the wrong type: each is refused by name at start,
// as are counts beyond what the node can run (100000 retraining threads crashed OpenMP).
TEST(RosNode, ParametersOfTheWrongTypeOrOutOfRangeStopTheNodeAtStartNamingThem) {
  const fs::path bundle = own_bundle("parameters");
  const std::vector<std::pair<std::string, std::string>> refused = {
      {"_threads:=2000", "/ile_p0/threads must be auto or an integer from 0 to 1024, not 2000"},
      {"_retrain_threads:=100000", "/ile_p1/retrain_threads must be an integer from 1 to 1024, not 100000"},
      {"_max_rate:=abc", "/ile_p2/max_rate must be a number, not abc"},
      {"_autosave:=maybe", "/ile_p3/autosave must be true or false, not maybe"},
      {"_kept_frames:=3000000000", "/ile_p4/kept_frames must be an integer from 1 to 100000"},
      {"_unknown_distance:=-1", "/ile_p5/unknown_distance must be a finite number >= 0 (0: off)"}};
  for (std::size_t i = 0; i < refused.size(); ++i) {
    NodeProcess node("ile_p" + std::to_string(i), bundle, {refused[i].first});
    EXPECT_EQ(node.wait(), 1) << refused[i].first << "\n" << node.log();
    EXPECT_NE(node.log().find(refused[i].second), std::string::npos) << node.log();
  }
  NodeProcess off("ile_p_off", bundle, {"_unknown_distance:=0"});  // 0: no threshold, as memory.unknown_distance
  EXPECT_TRUE(off.ready()) << off.log();
}

TEST(RosNode, AMissingOrDamagedBundleStopsTheNodeAtStartNamingTheFile) {
  NodeProcess missing("ile_missing", RosWorld::instance->dir.path() / "no-such-bundle");
  EXPECT_EQ(missing.wait(), 1);
  EXPECT_NE(missing.log().find("no-such-bundle/manifest.json: not found"), std::string::npos) << missing.log();

  const fs::path damaged = own_bundle("damaged");
  { std::ofstream(damaged / "labels.json", std::ios::app) << " "; }
  NodeProcess node("ile_damaged", damaged);
  EXPECT_EQ(node.wait(), 1);
  EXPECT_NE(node.log().find("labels.json"), std::string::npos) << node.log();
  EXPECT_NE(node.log().find("damaged"), std::string::npos) << node.log();

  NodeProcess unset("ile_unset", "");
  EXPECT_EQ(unset.wait(), 1);
  EXPECT_NE(unset.log().find("/ile_unset/bundle is not set"), std::string::npos) << unset.log();
}

// kill -9 during a teach (30 ms after the call, while its views are still arriving or being described) and during
// its save (at the first new file in the bundle): the restarted node opens the bundle with the old memory or the
// new one, never a torn one.
TEST(RosNode, AKillDuringTeachOrSaveLeavesTheOldOrTheNewMemory) {
  const fs::path bundle = own_bundle("killed");
  const auto names = [&] {
    std::set<std::string> found;
    for (const fs::directory_entry& entry : fs::directory_iterator(bundle)) found.insert(entry.path().filename());
    return found;
  };
  std::size_t labels = 10;
  int kept_new = 0;
  for (int attempt = 0; attempt < 6; ++attempt) {
    const bool during_save = attempt % 2 == 1;
    NodeProcess node("ile_killed", bundle);
    ASSERT_TRUE(node.ready()) << node.log();
    const std::set<std::string> before = names();
    std::atomic<bool> called{false};
    std::thread teaching([&] {
      ile_msgs::Teach call;
      call.request.label = "thing " + std::to_string(attempt);
      for (int i = 0; i < 20; ++i) call.request.views.push_back(message_of(checkerboard(i * 5 + attempt)));
      called = true;
      ros::service::call(node.service("teach"), call);  // fails when the node dies first
    });
    while (!called) std::this_thread::sleep_for(1ms);
    if (during_save) {
      const auto deadline = std::chrono::steady_clock::now() + 30s;
      while (names() == before && std::chrono::steady_clock::now() < deadline) std::this_thread::sleep_for(200us);
    } else {
      std::this_thread::sleep_for(30ms);
    }
    node.stop(SIGKILL);
    teaching.join();

    NodeProcess restarted("ile_killed", bundle);
    ASSERT_TRUE(restarted.ready()) << "attempt " << attempt << ": " << restarted.log();
    ile_msgs::Teach::Request probe;
    probe.label = "probe";
    probe.last_frames = 1;  // refused (no frames): reports the memory's size without changing it
    const auto reported = teach(restarted, probe);
    EXPECT_TRUE(reported.labels == labels || reported.labels == labels + 1)
        << "attempt " << attempt << ": " << reported.labels << " labels, before " << labels;
    kept_new += reported.labels == labels + 1;
    labels = reported.labels;
  }
  std::printf("kills during a save that kept the new memory: %d of 3\n", kept_new);
}

// A ResNet50 at 32 px (inc+d, 2 clusters a label) exported with its views, for ~retrain.
fs::path retrainable_bundle(std::string& failure) {
  const fs::path folder = RosWorld::instance->dir.path() / "retrainable";
  const auto trained = run_ile("run --data.train_per_class 10 --data.test_per_class 2 --data.classes_per_batch 5"
                               " --descriptor.kind resnet50 --encoder.input_size 32 --learner.variant inc+d"
                               " --memory.cap 2 --quiet --output.dir " + (folder / "run").string());
  if (trained.status != 0) failure = trained.output;
  const auto exported = run_ile("export --with-views --checkpoint " +
                                (folder / "run" / "checkpoints" / "step-000002.h5").string() + " --out " +
                                (folder / "bundle").string());
  if (exported.status != 0) failure += exported.output;
  return folder / "bundle";
}

TEST(RosNode, RetrainsOnTheActionWhileRecognisingAndACancelKeepsTheModel) {
  std::string failure;
  const fs::path bundle = retrainable_bundle(failure);
  ASSERT_EQ(failure, "");
  using Client = actionlib::SimpleActionClient<ile_msgs::RetrainAction>;
  {
    NodeProcess node("ile_retrains", bundle);
    ASSERT_TRUE(node.ready()) << node.log();
    Recognitions recognitions(node);
    ASSERT_TRUE(recognitions.connected()) << node.log();
    Camera camera(node);
    ASSERT_TRUE(camera.connected()) << node.log();
    Client client(node.topic("retrain"), true);
    ASSERT_TRUE(client.waitForServer(ros::Duration(30))) << node.log();

    // Frames at 10 Hz all along, stamped with their index.
    std::atomic<bool> showing{true};
    std::thread frames([&] {
      const std::vector<cv::Mat> images = ile::testing::small_fashion_mnist_test_images();
      for (std::uint32_t i = 0; showing; ++i) {
        camera.show(images[i % images.size()], i);  // sleeps 120 ms
      }
    });
    struct Shown {  // the frames stopped however the test ends
      std::atomic<bool>& showing;
      std::thread& frames;
      ~Shown() {
        showing = false;
        if (frames.joinable()) frames.join();
      }
    } shown{showing, frames};
    ASSERT_FALSE(recognitions.at_least(3).empty()) << node.log();

    std::mutex mutex;
    std::vector<ile_msgs::RetrainFeedback> feedback;
    std::size_t recognised_at_first_feedback = 0;
    ile_msgs::RetrainGoal goal;
    goal.head_epochs = 1;
    goal.all_epochs = 3;
    client.sendGoal(goal, Client::SimpleDoneCallback(), Client::SimpleActiveCallback(),
                    [&](const ile_msgs::RetrainFeedbackConstPtr& f) {
                      std::lock_guard<std::mutex> lock(mutex);
                      if (feedback.empty()) recognised_at_first_feedback = recognitions.at_least(0).size();
                      feedback.push_back(*f);
                    });
    ASSERT_TRUE(client.waitForResult(ros::Duration(300))) << node.log();
    const std::size_t recognised_at_result = recognitions.at_least(0).size();
    EXPECT_EQ(client.getState(), actionlib::SimpleClientGoalState::SUCCEEDED) << node.log();
    const ile_msgs::RetrainResultConstPtr result = client.getResult();
    EXPECT_TRUE(result->success) << result->message;
    EXPECT_EQ(result->model_version, 1u);
    EXPECT_NE(result->message.find("saved"), std::string::npos) << result->message;  // autosave
    {
      std::lock_guard<std::mutex> lock(mutex);
      ASSERT_FALSE(feedback.empty());
      std::set<std::string> phases;
      for (const auto& f : feedback) {
        phases.insert(f.phase);
        EXPECT_GE(f.progress, 0);
        EXPECT_LE(f.progress, 1);
      }
      EXPECT_EQ(phases.count("all layers"), 1u);
      // Recognitions kept coming while it trained.
      EXPECT_GT(recognised_at_result, recognised_at_first_feedback + 2) << node.log();
    }
    // The frames after it are recognised by the new model.
    const auto later = recognitions.at_least(recognised_at_result + 3);
    ASSERT_GE(later.size(), recognised_at_result + 3) << node.log();
    EXPECT_EQ(later.back().model_version, 1u);

    // A cancelled retrain keeps model version 1.
    goal.head_epochs = 1;
    goal.all_epochs = 1000;
    std::atomic<bool> training{false};
    client.sendGoal(goal, Client::SimpleDoneCallback(), Client::SimpleActiveCallback(),
                    [&](const ile_msgs::RetrainFeedbackConstPtr& f) {
                      if (f->phase == "all layers") training = true;
                    });
    for (int i = 0; i < 600 && !training; ++i) std::this_thread::sleep_for(100ms);
    ASSERT_TRUE(training) << node.log();
    client.cancelGoal();
    ASSERT_TRUE(client.waitForResult(ros::Duration(60))) << node.log();
    EXPECT_EQ(client.getState(), actionlib::SimpleClientGoalState::PREEMPTED) << node.log();
    EXPECT_FALSE(client.getResult()->success);
    EXPECT_EQ(client.getResult()->model_version, 1u);
  }
  // The retrained model was saved: a restarted node classifies with version 1.
  NodeProcess restarted("ile_retrains", bundle);
  ASSERT_TRUE(restarted.ready()) << restarted.log();
  ile_msgs::Classify classify;
  classify.request.image = message_of(checkerboard(3), 9);
  ASSERT_TRUE(ros::service::call(restarted.service("classify"), classify)) << restarted.log();
  EXPECT_EQ(classify.response.recognition.model_version, 1u);

  // A bundle without views: the action aborts, naming why.
  NodeProcess plain("ile_no_views", RosWorld::instance->bundle);
  ASSERT_TRUE(plain.ready()) << plain.log();
  Client client(plain.topic("retrain"), true);
  ASSERT_TRUE(client.waitForServer(ros::Duration(30))) << plain.log();
  client.sendGoal(ile_msgs::RetrainGoal());
  ASSERT_TRUE(client.waitForResult(ros::Duration(30))) << plain.log();
  EXPECT_EQ(client.getState(), actionlib::SimpleClientGoalState::ABORTED);
  EXPECT_NE(client.getResult()->message.find("--with-views"), std::string::npos) << client.getResult()->message;
}

}  // namespace

namespace {

// The node from configs/ros/ile.launch, and the Python clients on the generated messages: rosservice, rostopic
// and rospy (build/ros/setup.sh's paths, which CTest sets).
TEST(RosNode, TheLaunchFileStartsItAndPythonClientsUseItsMessages) {
  const fs::path bundle = own_bundle("launched");
  setenv("PYTHONUNBUFFERED", "1", 1);  // roslaunch's log, whole when a check fails
  struct Stopped {  // roslaunch stopped however the test ends
    pid_t pid;
    ~Stopped() {
      if (pid > 0 && kill(pid, SIGINT) == 0) wait_for(pid);
    }
  };
  const pid_t launch = ile::testing::start_program({"roslaunch", ile::testing::source_dir() + "/configs/ros/ile.launch",
                              "bundle:=" + bundle.string(), "camera:=/launched/camera", "threads:=1"},
                             RosWorld::instance->dir.path() / "roslaunch.log");
  Stopped stopped{launch};
  const auto log = [] { return ile::testing::read_text(RosWorld::instance->dir.path() / "roslaunch.log"); };
  ASSERT_TRUE(ros::service::waitForService("/ile/teach", ros::Duration(60))) << log();

  ros::NodeHandle handle;
  ros::Publisher camera = handle.advertise<sensor_msgs::Image>("/launched/camera", 10);
  for (int i = 0; i < 100 && camera.getNumSubscribers() == 0; ++i) std::this_thread::sleep_for(50ms);
  ASSERT_GT(camera.getNumSubscribers(), 0u) << log();
  std::atomic<bool> showing{true};
  std::thread frames([&] {
    for (int i = 0; showing; ++i) {
      camera.publish(message_of(checkerboard(i % 30), 42));
      std::this_thread::sleep_for(100ms);
    }
  });
  const auto echoed = ile::testing::run_shell("timeout 30 rostopic echo -n 1 /ile/recognition 2>&1");
  const auto taught = ile::testing::run_shell(
      "timeout 30 rosservice call /ile/teach \"{label: 'board', views: [], last_frames: 3}\" 2>&1");
  const auto python = ile::testing::run_shell(
      "timeout 30 /usr/bin/python3 -c \"import rospy; from ile_msgs.srv import Classify; "
      "from ile_msgs.msg import Recognition, RetrainAction; "
      "print('fields', ' '.join(Recognition.__slots__))\" 2>&1");
  showing = false;
  frames.join();
  kill(launch, SIGINT);
  EXPECT_EQ(wait_for(launch), 0) << log();
  stopped.pid = -1;

  EXPECT_EQ(echoed.status, 0) << echoed.output;
  EXPECT_NE(echoed.output.find("frame_id: \"camera\""), std::string::npos) << echoed.output;
  EXPECT_NE(echoed.output.find("secs: 42"), std::string::npos) << echoed.output;
  EXPECT_NE(echoed.output.find("top_labels: \n  - "), std::string::npos) << echoed.output;
  EXPECT_EQ(taught.status, 0) << taught.output;
  EXPECT_NE(taught.output.find("success: True"), std::string::npos) << taught.output;
  EXPECT_NE(taught.output.find("labels: 11"), std::string::npos) << taught.output;
  EXPECT_NE(python.output.find("fields header label confidence distance unknown top_labels top_scores model_version"),
            std::string::npos)
      << python.output;
}

}  // namespace
