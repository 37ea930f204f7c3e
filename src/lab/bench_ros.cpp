// `ile bench ros`: ile-ros on a real master of its own on 127.0.0.1, fed a camera stream by the bench itself;
// what a robot waits for from a frame's stamp to its recognition, beside Recognizer::classify's own latency, and
// the same while the node retrains itself (~retrain) on a bundle with views.
#include "bench_ros.h"

#include "bench_support.h"
#include "cli/options.h"

#include "ile/data/clock.h"
#include "ile/data/temp_dir.h"
#include "ile/dist/world.h"
#include "ile/io/recognizer.h"
#include "ile/runtime/process.h"
#include "ile/runtime/threads.h"

#include <actionlib/client/simple_action_client.h>
#include <ile_msgs/Recognition.h>
#include <ile_msgs/RetrainAction.h>
#include <opencv2/imgproc.hpp>
#include <ros/ros.h>
#include <sensor_msgs/Image.h>

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <sstream>
#include <thread>

namespace ile::lab {

using namespace cli;  // the product's command-line helpers

namespace {

namespace fs = std::filesystem;

struct RosBench {
  fs::path bundle;
  fs::path node;  // ile-ros; default: beside this executable
  std::vector<std::string> threads = {"1", "auto"};
  double seconds = 10;
  double rate = 30;
  int width = 640, height = 480;
  int repeats = 200;  // Recognizer::classify calls, for its p99
  // The retrain row's goal: phase 1 and phase 2 epochs (0: the bundle's), and the longest it may take.
  std::vector<int> retrain_epochs = {0, 0};
  double retrain_limit = 1800;
  BenchJsonOut out;
};

// A child process in a process group of its own (a Ctrl-C at the terminal reaches the bench alone), output into
// `log`; stopped with SIGINT, then SIGKILL, at the end.
class Child {
 public:
  Child(const std::vector<std::string>& words, const fs::path& log) : log_(log) {
    pid_ = fork();
    if (pid_ == 0) {
      std::vector<char*> argv;
      for (const std::string& word : words) argv.push_back(const_cast<char*>(word.c_str()));
      argv.push_back(nullptr);
      const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      dup2(fd, 1);
      dup2(fd, 2);
      setpgid(0, 0);
      execvp(argv[0], argv.data());
      _exit(127);
    }
    if (pid_ < 0) throw std::runtime_error("bench ros: cannot start " + words.front());
  }
  ~Child() {
    kill(pid_, SIGINT);
    for (int i = 0; i < 50; ++i) {
      if (waitpid(pid_, nullptr, WNOHANG) == pid_) return;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
  }
  Child(const Child&) = delete;
  Child& operator=(const Child&) = delete;
  pid_t pid() const { return pid_; }
  std::string log() const {
    std::ifstream in(log_);
    std::ostringstream text;
    text << in.rdbuf();
    return text.str();
  }

 private:
  pid_t pid_ = -1;
  fs::path log_;
};

struct StreamFigures {
  double p50 = 0, p99 = 0;     // ms from a frame's stamp to its recognition's arrival here
  std::size_t published = 0, recognised = 0;
  double node_cores = 0;       // the node's CPU time over the window / the window
  double longest_gap = 0;      // s between two recognitions
  double seconds = 0;          // the window
};

// The measured window: by default b.seconds; `start` runs as it opens, and a window with `finished` lasts until
// that returns true.
struct Window {
  std::function<void()> start;
  std::function<bool()> finished;
};

// Publishes `b.rate` frames per second for the window (after 2 s of warm-up, in which threads = auto follows
// the load) to a node already subscribed, and measures what comes back.
StreamFigures measure_stream(const RosBench& b, const std::string& name, pid_t node, const cv::Mat& frame,
                             const Window& window = {}) {
  ros::NodeHandle handle;
  std::mutex mutex;
  std::vector<double> latencies, arrivals;
  std::set<std::uint64_t> measured_stamps;
  bool measuring = false;
  const auto start = std::chrono::steady_clock::now();
  ros::Subscriber recognitions = handle.subscribe<ile_msgs::Recognition>(
      "/" + name + "/recognition", 100, [&](const ile_msgs::RecognitionConstPtr& r) {
        const double now = ros::Time::now().toSec();
        std::lock_guard<std::mutex> lock(mutex);
        if (!measuring || measured_stamps.count(r->header.stamp.toNSec()) == 0) return;
        latencies.push_back((now - r->header.stamp.toSec()) * 1e3);
        arrivals.push_back(seconds_since(start));
      },
      ros::VoidConstPtr(), ros::TransportHints().tcpNoDelay());
  ros::Publisher camera = handle.advertise<sensor_msgs::Image>("/" + name + "/camera", 1);
  for (int i = 0; i < 200 && (camera.getNumSubscribers() == 0 || recognitions.getNumPublishers() == 0); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  if (camera.getNumSubscribers() == 0 || recognitions.getNumPublishers() == 0)
    throw std::runtime_error("bench ros: the node did not connect to the bench's topics in 10 s");

  sensor_msgs::Image message;
  message.header.frame_id = "bench";
  message.width = static_cast<std::uint32_t>(frame.cols);
  message.height = static_cast<std::uint32_t>(frame.rows);
  message.encoding = "bgr8";
  message.step = static_cast<std::uint32_t>(frame.cols * 3);
  message.data.assign(frame.data, frame.data + frame.total() * 3);
  const auto period = std::chrono::duration<double>(1.0 / b.rate);
  StreamFigures f;
  double cpu_at_start = 0;
  auto next = std::chrono::steady_clock::now();
  const auto warm_end = next + std::chrono::duration<double>(2.0);
  const auto end = warm_end + std::chrono::duration<double>(b.seconds);
  std::chrono::steady_clock::time_point opened;
  while (window.finished ? !(measuring && window.finished()) : std::chrono::steady_clock::now() < end) {
    const bool in_window = std::chrono::steady_clock::now() >= warm_end;
    if (in_window && !measuring) {
      {
        std::lock_guard<std::mutex> lock(mutex);
        measuring = true;
        cpu_at_start = runtime::cpu_seconds_of(node);
        opened = std::chrono::steady_clock::now();
      }
      if (window.start) window.start();
    }
    message.header.stamp = ros::Time::now();
    if (in_window) {
      std::lock_guard<std::mutex> lock(mutex);
      measured_stamps.insert(message.header.stamp.toNSec());
      ++f.published;
    }
    camera.publish(message);
    next += std::chrono::duration_cast<std::chrono::steady_clock::duration>(period);
    std::this_thread::sleep_until(next);
  }
  const double cpu_used = runtime::cpu_seconds_of(node) - cpu_at_start;
  f.seconds = seconds_since(opened);
  std::this_thread::sleep_for(std::chrono::seconds(1));  // the last recognitions
  std::lock_guard<std::mutex> lock(mutex);
  measuring = false;
  f.recognised = latencies.size();
  if (latencies.empty()) throw std::runtime_error("bench ros: no recognition came back");
  std::sort(latencies.begin(), latencies.end());
  f.p50 = latencies[latencies.size() / 2];
  f.p99 = latencies[std::min(latencies.size() - 1, latencies.size() * 99 / 100)];
  f.node_cores = cpu_used / f.seconds;
  for (std::size_t i = 1; i < arrivals.size(); ++i) f.longest_gap = std::max(f.longest_gap, arrivals[i] - arrivals[i - 1]);
  return f;
}

void bench_ros(const RosBench& b) {
  for (const std::string& threads : b.threads)
    if (threads != "auto" && (threads.empty() || threads.find_first_not_of("0123456789") != std::string::npos))
      throw CLI::ValidationError("--threads", "\"" + threads + "\" is neither an integer nor auto");
  b.out.stage();
  const fs::path node = b.node.empty() ? fs::read_symlink("/proc/self/exe").parent_path() / "ile-ros" : b.node;
  if (!fs::exists(node)) throw std::runtime_error(node.string() + ": no ile-ros there (give --node)");
  const TempDir dir("ile-bench-ros");
  const int port = dist::free_port();
  const std::string uri = "http://127.0.0.1:" + std::to_string(port);
  setenv("ROS_MASTER_URI", uri.c_str(), 1);
  setenv("ROS_IP", "127.0.0.1", 1);
  setenv("ROS_HOME", dir.path().c_str(), 1);
  const Child master({"rosmaster", "--core", "-p", std::to_string(port)}, dir.path() / "master.log");
  int argc = 1;
  char program[] = "ile-bench-ros";
  char* argv[] = {program, nullptr};
  ros::init(argc, argv, "ile_bench_ros", ros::init_options::NoSigintHandler);
  for (int i = 0; i < 100 && !ros::master::check(); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  if (!ros::master::check()) throw std::runtime_error("bench ros: rosmaster did not start:\n" + master.log());
  ros::start();
  ros::AsyncSpinner spinner(1);
  spinner.start();

  cv::Mat frame;
  cv::resize(synthetic_view(0, 0, 256, 7), frame, cv::Size(b.width, b.height));
  std::printf("bundle %s; ile-ros on a master at %s, %dx%d bgr8 frames at %.0f Hz for %.0f s (after 2 s of "
              "warm-up); latency from a frame's stamp to its recognition's arrival here\n",
              b.bundle.string().c_str(), uri.c_str(), b.width, b.height, b.rate, b.seconds);
  std::printf("| ~threads | p50 ms | p99 ms | Recognizer::classify p99 ms | p99 / classify p99 | classify p99 at %.0f Hz "
              "ms | p99 / it | frames | recognised | dropped | node CPU (cores) | longest gap s |\n"
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
              b.rate);
  nlohmann::json out = {{"bundle", b.bundle.string()}, {"width", b.width}, {"height", b.height}, {"rate", b.rate},
                        {"seconds", b.seconds}};
  // Recognizer::classify's p99 in this process at the node's threads: calls one after another, and one a frame
  // apart (between frames other work takes the caches, as it does in the node).
  struct ClassifyP99 {
    double back_to_back = 0, at_rate = 0;
  };
  // A table row, printed, and its figures.
  const auto row = [](const std::string& setting, const StreamFigures& f, const ClassifyP99& classify) {
    const std::size_t dropped = f.published - f.recognised;
    const auto over = [&](double classify_p99) { return classify_p99 > 0 ? f.p99 / classify_p99 : 0; };
    const double ratio = over(classify.back_to_back), ratio_at_rate = over(classify.at_rate);
    std::printf("| %s | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f | %zu | %zu | %zu | %.2f | %.3f |\n", setting.c_str(),
                f.p50, f.p99, classify.back_to_back, ratio, classify.at_rate, ratio_at_rate, f.published, f.recognised,
                dropped, f.node_cores, f.longest_gap);
    std::fflush(stdout);
    return nlohmann::json{{"p50_ms", f.p50},
                          {"p99_ms", f.p99},
                          {"classify_p99_ms", classify.back_to_back},
                          {"p99_ratio_to_classify", ratio},
                          {"classify_at_rate_p99_ms", classify.at_rate},
                          {"p99_ratio_to_classify_at_rate", ratio_at_rate},
                          {"frames", f.published},
                          {"recognised", f.recognised},
                          {"dropped", dropped},
                          {"node_cores", f.node_cores},
                          {"longest_gap_seconds", f.longest_gap}};
  };
  std::map<std::string, ClassifyP99> classify_p99_of;
  bool with_views = false;
  for (const std::string& threads : b.threads) {
    // Recognizer::classify alone in this process first, at the same threads, then the node.
    ClassifyP99 classify_p99;
    {
      Recognizer recognizer = Recognizer::open(b.bundle, {threads == "auto" ? runtime::kAutoThreads : std::stoi(threads)});
      classify_p99.back_to_back = classify_latencies(recognizer, {frame}, b.repeats).p99;
      classify_p99.at_rate =
          classify_latencies(recognizer, {frame}, b.repeats, std::chrono::duration<double>(1.0 / b.rate)).p99;
      with_views = recognizer.has_views();
    }
    const std::string name = "ile_bench";
    const Child ile({node.string(), "__name:=" + name, "_bundle:=" + b.bundle.string(), "_threads:=" + threads,
                     "image:=/" + name + "/camera"},
                    dir.path() / ("node-" + threads + ".log"));
    if (!ros::service::waitForService("/" + name + "/classify", ros::Duration(60)))
      throw std::runtime_error("bench ros: ile-ros did not start:\n" + ile.log());
    const StreamFigures f = measure_stream(b, name, ile.pid(), frame);
    out["threads"][threads] = row(threads, f, classify_p99);
    classify_p99_of[threads] = classify_p99;
  }

  // The same stream while the node retrains, at its default threads (auto) and ~retrain_threads (1), on a copy of
  // the bundle (the node does not save it): the window lasts the retrain.
  if (!with_views) {
    std::printf("(no retrain row: %s holds no views; export it with --with-views)\n", b.bundle.string().c_str());
  } else {
    const fs::path copy = dir.path() / "bundle";
    fs::copy(b.bundle, copy);
    const std::string name = "ile_bench";
    const Child ile({node.string(), "__name:=" + name, "_bundle:=" + copy.string(), "_threads:=auto",
                     "_autosave:=false", "image:=/" + name + "/camera"},
                    dir.path() / "node-retraining.log");
    using Client = actionlib::SimpleActionClient<ile_msgs::RetrainAction>;
    Client client("/" + name + "/retrain", true);
    if (!client.waitForServer(ros::Duration(60)))
      throw std::runtime_error("bench ros: ile-ros's ~retrain did not start:\n" + ile.log());
    ile_msgs::RetrainGoal goal;
    goal.head_epochs = static_cast<std::uint32_t>(b.retrain_epochs[0]);
    goal.all_epochs = static_cast<std::uint32_t>(b.retrain_epochs[1]);
    std::chrono::steady_clock::time_point sent;
    const StreamFigures f = measure_stream(
        b, name, ile.pid(), frame,
        {[&] {
           client.sendGoal(goal);
           sent = std::chrono::steady_clock::now();
         },
         [&] { return client.getState().isDone() || seconds_since(sent) > b.retrain_limit; }});
    if (client.getState() != actionlib::SimpleClientGoalState::SUCCEEDED)
      throw std::runtime_error("bench ros: the retrain did not succeed (" + client.getState().toString() + ": " +
                               client.getState().getText() + ") within " + std::to_string(b.retrain_limit) + " s:\n" +
                               ile.log());
    out["retraining"] =
        row("auto, during a ~retrain", f, classify_p99_of.count("auto") > 0 ? classify_p99_of["auto"] : ClassifyP99{});
    out["retraining"]["retrain_seconds"] = f.seconds;
    out["retraining"]["retrain_message"] = client.getResult()->message;
  }
  spinner.stop();
  ros::shutdown();
  b.out.write(out, "ros");
}

}  // namespace

void add_ros_benchmark(CLI::App& bench) {
  auto* command = bench.add_subcommand(
      "ros", "ile-ros on a master of its own on 127.0.0.1 fed a camera stream: latency from a frame's stamp to its "
             "recognition (p50, p99) beside Recognizer::classify's p99 at the same threads, frames dropped, CPU; "
             "then the same during a ~retrain when the bundle has views");
  auto b = std::make_shared<RosBench>();
  command->add_option("--bundle", b->bundle, "bundle folder from `ile export`")->required();
  command->add_option("--node", b->node, "the ile-ros executable (default: beside ile)");
  command->add_option("--threads", b->threads, "the node's ~threads, each measured in turn (integers or auto)")
      ->delimiter(',')
      ->capture_default_str();
  command->add_option("--seconds", b->seconds, "measured stream per setting")->check(CLI::Range(0.5, 3600.0))
      ->capture_default_str();
  command->add_option("--rate", b->rate, "frames per second published")->check(CLI::Range(1.0, 1000.0))
      ->capture_default_str();
  command->add_option("--width", b->width, "frame width")->check(CLI::Range(16, 8192))->capture_default_str();
  command->add_option("--height", b->height, "frame height")->check(CLI::Range(16, 8192))->capture_default_str();
  command->add_option("--repeats", b->repeats,
                      "Recognizer::classify calls for its p99s (back to back, then one a frame apart)")
      ->check(count_within(1, 1e9))
      ->capture_default_str();
  command->add_option("--retrain-epochs", b->retrain_epochs,
                      "the retrain row's phase 1 and phase 2 epochs (0: the bundle's); the row needs a bundle "
                      "exported --with-views")
      ->expected(2)
      ->delimiter(',')
      ->check(CLI::Range(0, 100000))
      ->capture_default_str();
  command->add_option("--retrain-limit", b->retrain_limit, "seconds the retrain may take")
      ->check(CLI::Range(1.0, 86400.0))
      ->capture_default_str();
  b->out.add_options(*command);
  command->callback([b] { bench_ros(*b); });
}

}  // namespace ile::lab
