// ile-ros: a ROS 1 node over ile::Recognizer (configs/ros/ile.launch, README "A ROS node"). It recognises the
// frames of `image`, publishes `~recognition`, serves `~teach`, `~classify` and `~save`, and the action
// `~retrain`. ROS only converts here; the work is FrameRecognizer's.
#include "frame_recognizer.h"
#include "image_message.h"

#include "ile/runtime/process.h"
#include "ile/runtime/threads.h"

#include <actionlib/server/simple_action_server.h>
#include <ile_msgs/Classify.h>
#include <ile_msgs/Recognition.h>
#include <ile_msgs/RetrainAction.h>
#include <ile_msgs/Teach.h>
#include <image_transport/image_transport.h>
#include <ros/ros.h>
#include <spdlog/spdlog.h>
#include <std_srvs/Trigger.h>

#include <chrono>
#include <cmath>
#include <memory>
#include <sstream>
#include <stdexcept>

namespace {

// Runs before every shared library's constructor, so before libgomp reads its environment (as `ile` does).
void before_the_libraries(int, char** argv, char** envp) { ile::runtime::bound_openmp_spinning(argv, envp); }
__attribute__((section(".preinit_array"), used)) void (*const kBeforeTheLibraries)(int, char**, char**) =
    before_the_libraries;

ile_msgs::Recognition message_of(const ile::Recognition& r, const std_msgs::Header& header) {
  ile_msgs::Recognition m;
  m.header = header;
  m.label = r.label;
  m.confidence = r.confidence;
  m.distance = r.distance;
  m.unknown = r.unknown;
  m.top_labels = r.top_labels;
  m.top_scores = r.top_scores;
  m.model_version = r.model_version;
  return m;
}

// What a private parameter holds, for messages ("abc", 3000000000.0).
std::string shown(XmlRpc::XmlRpcValue& value) {
  std::ostringstream text;
  value.write(text);
  return text.str();
}

// Private parameters of one type each, or `fallback` when unset: a value of another type, or out of range, is
// refused by name (roscpp's param() would quietly give the default for "abc").
double number_parameter(ros::NodeHandle& node, const std::string& name, double fallback) {
  XmlRpc::XmlRpcValue value;
  if (!node.getParam(name, value)) return fallback;
  if (value.getType() == XmlRpc::XmlRpcValue::TypeDouble) return static_cast<double>(value);
  if (value.getType() == XmlRpc::XmlRpcValue::TypeInt) return static_cast<int>(value);
  throw std::invalid_argument(node.resolveName(name) + " must be a number, not " + shown(value));
}

// `also` names what else the parameter may be, for the message ("auto or ").
int integer_parameter(ros::NodeHandle& node, const std::string& name, int fallback, int least, int most,
                      const std::string& also = "") {
  XmlRpc::XmlRpcValue value;
  if (!node.getParam(name, value)) return fallback;
  if (value.getType() != XmlRpc::XmlRpcValue::TypeInt || static_cast<int>(value) < least ||
      static_cast<int>(value) > most)
    throw std::invalid_argument(node.resolveName(name) + " must be " + also + "an integer from " +
                                std::to_string(least) + " to " + std::to_string(most) + ", not " + shown(value));
  return static_cast<int>(value);
}

bool bool_parameter(ros::NodeHandle& node, const std::string& name, bool fallback) {
  XmlRpc::XmlRpcValue value;
  if (!node.getParam(name, value)) return fallback;
  if (value.getType() != XmlRpc::XmlRpcValue::TypeBoolean)
    throw std::invalid_argument(node.resolveName(name) + " must be true or false, not " + shown(value));
  return static_cast<bool>(value);
}

// ~threads: an integer (0 = all cores) or "auto".
int threads_parameter(ros::NodeHandle& node) {
  XmlRpc::XmlRpcValue value;
  if (!node.getParam("threads", value)) return ile::runtime::kAutoThreads;
  if (value.getType() == XmlRpc::XmlRpcValue::TypeString && static_cast<std::string>(value) == "auto")
    return ile::runtime::kAutoThreads;
  return integer_parameter(node, "threads", ile::runtime::kAutoThreads, 0, ile::runtime::kMostThreads, "auto or ");
}

class Node {
 public:
  explicit Node(ros::NodeHandle& node)
      : private_(node),
        public_(),
        transport_(public_),
        retrain_(private_, "retrain", [this](const ile_msgs::RetrainGoalConstPtr& goal) { on_retrain(*goal); }, false) {
    std::string bundle;
    if (!private_.getParam("bundle", bundle) || bundle.empty())
      throw std::invalid_argument(private_.resolveName("bundle") + " is not set: the bundle folder `ile export` wrote");
    ile::RecognizerOptions options;
    options.threads = threads_parameter(private_);
    if (private_.hasParam("unknown_distance")) {
      const double distance = number_parameter(private_, "unknown_distance", 0);
      if (!(distance >= 0) || !std::isfinite(distance))
        throw std::invalid_argument(private_.resolveName("unknown_distance") +
                                    " must be a finite number >= 0 (0: off), not " + std::to_string(distance));
      options.unknown_distance = static_cast<float>(distance);
    }
    ile::ros::FrameRecognizerOptions frames;
    frames.max_rate = number_parameter(private_, "max_rate", 0.0);
    frames.autosave = bool_parameter(private_, "autosave", true);
    frames.kept_frames = static_cast<std::size_t>(
        integer_parameter(private_, "kept_frames", static_cast<int>(frames.kept_frames), 1, kMostKeptFrames));
    retrain_threads_ = integer_parameter(private_, "retrain_threads", 1, 1, ile::runtime::kMostThreads);

    recognitions_ = private_.advertise<ile_msgs::Recognition>("recognition", 10);
    recognizer_ = std::make_unique<ile::ros::FrameRecognizer>(
        ile::Recognizer::open(bundle, options), frames,
        [this](const ile::ros::Frame& frame, const ile::Recognition& r) {
          std_msgs::Header header;
          header.stamp.fromNSec(static_cast<std::uint64_t>(frame.stamp_ns));
          header.frame_id = frame.frame_id;
          recognitions_.publish(message_of(r, header));
        });
    // Queue 1: the newest frame wins in ROS's queue too. No Nagle delay on the frames' connection.
    images_ = transport_.subscribe("image", 1, &Node::on_image, this,
                                   image_transport::TransportHints("raw", ros::TransportHints().tcpNoDelay()));
    teach_ = private_.advertiseService("teach", &Node::on_teach, this);
    classify_ = private_.advertiseService("classify", &Node::on_classify, this);
    save_ = private_.advertiseService("save", &Node::on_save, this);
    retrain_.start();
    ROS_INFO("ile: bundle %s, recognising %s into %s (max_rate %g Hz, autosave %s)", bundle.c_str(),
             images_.getTopic().c_str(), recognitions_.getTopic().c_str(), frames.max_rate,
             frames.autosave ? "on" : "off");
  }

  // By spdlog, as the Recognizer logs: ROS_INFO printed nothing here, ROS having shut down by now.
  ~Node() {
    const ile::ros::FrameCounts counts = recognizer_->counts();
    spdlog::info("ile: {} frames received, {} recognised, {} dropped for newer ones, {} failed, {} refused (not an "
                 "image it takes)",
                 counts.received, counts.recognised, counts.dropped, counts.failed, counts.refused);
  }

 private:
  void on_image(const sensor_msgs::ImageConstPtr& message) {
    std::string problem;
    const cv_bridge::CvImageConstPtr image = ile::ros::shared_image_of(message, problem);
    if (!image) {
      recognizer_->refuse_frame();
      ROS_WARN_THROTTLE(5, "ile: frame refused: %s", problem.c_str());
      return;
    }
    recognizer_->receive({image->image, static_cast<std::int64_t>(message->header.stamp.toNSec()),
                          message->header.frame_id, std::shared_ptr<const void>(image.get(), [image](const void*) {})});
  }

  bool on_teach(ile_msgs::Teach::Request& request, ile_msgs::Teach::Response& response) {
    std::vector<cv::Mat> views;
    for (std::size_t i = 0; i < request.views.size(); ++i) {
      std::string problem;
      views.push_back(ile::ros::image_of(request.views[i], problem));
      if (views.back().empty()) return refuse(response, "view " + std::to_string(i) + ": " + problem);
    }
    try {
      const ile::ros::TeachOutcome outcome = recognizer_->teach(request.label, views, request.last_frames);
      response.success = outcome.success;
      response.message = outcome.message;
      response.clusters = static_cast<std::uint32_t>(outcome.clusters);
      response.labels = static_cast<std::uint32_t>(outcome.labels);
    } catch (const std::exception& e) {
      return refuse(response, e.what());
    }
    if (response.success)
      ROS_INFO("ile: %s", response.message.c_str());
    else
      ROS_WARN("ile: teach refused: %s", response.message.c_str());
    return true;
  }

  // A bad image throws: roscpp catches it, logs it and fails the call with its message, which the caller sees.
  bool on_classify(ile_msgs::Classify::Request& request, ile_msgs::Classify::Response& response) {
    std::string problem;
    const cv::Mat image = ile::ros::image_of(request.image, problem);
    if (image.empty()) throw std::invalid_argument("ile classify: " + problem);
    response.recognition = message_of(recognizer_->classify(image), request.image.header);
    return true;
  }

  // In the action server's own thread, so that frames, teaches and classifies go on meanwhile. A cancel, a newer
  // goal (SimpleActionServer's preemption) or the node's shutdown stops it at the next minibatch: the old model
  // stays.
  void on_retrain(const ile_msgs::RetrainGoal& goal) {
    ile_msgs::RetrainResult result;
    if (goal.head_epochs > kMostEpochs || goal.all_epochs > kMostEpochs) {
      result.message = "epochs must be at most " + std::to_string(kMostEpochs);
      result.model_version = recognizer_->model_version();
      retrain_.setAborted(result, result.message);
      return;
    }
    ile::RetrainOptions options;
    if (goal.head_epochs > 0) options.head_epochs = static_cast<int>(goal.head_epochs);
    if (goal.all_epochs > 0) options.all_epochs = static_cast<int>(goal.all_epochs);
    options.threads = retrain_threads_;
    std::string phase;
    auto last_feedback = std::chrono::steady_clock::now() - std::chrono::seconds(1);
    try {
      const ile::ros::FrameRecognizer::RetrainResult done =
          recognizer_->retrain(options, [&](const ile::RetrainProgress& p) {
            if (retrain_.isPreemptRequested() || !ros::ok()) return false;
            // At most 10 feedbacks a second, and each new phase at once.
            const auto now = std::chrono::steady_clock::now();
            if (p.phase != phase || now - last_feedback >= std::chrono::milliseconds(100)) {
              ile_msgs::RetrainFeedback feedback;
              feedback.phase = phase = p.phase;
              feedback.progress = p.progress;
              feedback.eta_seconds = p.eta_seconds;
              retrain_.publishFeedback(feedback);
              last_feedback = now;
            }
            return true;
          });
      result.success = done.outcome.completed;
      result.message = done.message;
      result.model_version = done.outcome.model_version;
      ROS_INFO("ile: retrain: %s", result.message.c_str());
      if (done.outcome.completed)
        retrain_.setSucceeded(result, result.message);
      else
        retrain_.setPreempted(result, result.message);
    } catch (const std::exception& e) {  // no views, a retrain under way, a failed finetune: the old model stays
      result.success = false;
      result.message = e.what();
      result.model_version = recognizer_->model_version();
      ROS_WARN("ile: retrain failed: %s", e.what());
      retrain_.setAborted(result, result.message);
    }
  }

  bool on_save(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& response) {
    try {
      recognizer_->save();
      response.success = true;
      response.message = "saved";
    } catch (const std::exception& e) {
      response.success = false;
      response.message = e.what();
      ROS_ERROR("ile: save failed: %s", e.what());
    }
    return true;
  }

  // A teach refused before the memory saw it: the answer still gives the memory's clusters and labels.
  bool refuse(ile_msgs::Teach::Response& response, const std::string& why) const {
    response.success = false;
    response.message = why;
    response.clusters = static_cast<std::uint32_t>(recognizer_->clusters());
    response.labels = static_cast<std::uint32_t>(recognizer_->label_count());
    ROS_WARN("ile: refused: %s", why.c_str());
    return true;
  }

  ros::NodeHandle private_, public_;
  image_transport::ImageTransport transport_;
  ros::Publisher recognitions_;
  std::unique_ptr<ile::ros::FrameRecognizer> recognizer_;
  image_transport::Subscriber images_;
  ros::ServiceServer teach_, classify_, save_;
  int retrain_threads_ = 1;
  static constexpr std::uint32_t kMostEpochs = 100000;  // as `ile retrain`
  static constexpr int kMostKeptFrames = 100000;  // an hour at 30 Hz; each frame keeps its image
  actionlib::SimpleActionServer<ile_msgs::RetrainAction> retrain_;  // after recognizer_: it stops first
};

}  // namespace

int main(int argc, char** argv) {
  ile::runtime::configure_process();
  ros::init(argc, argv, "ile");
  ros::NodeHandle private_node("~");
  try {
    Node node(private_node);
    ros::spin();
  } catch (const std::exception& e) {
    ROS_FATAL("ile: %s", e.what());
    return 1;
  }
  return 0;
}
