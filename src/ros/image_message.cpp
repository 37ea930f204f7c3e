#include "image_message.h"

#include <sensor_msgs/image_encodings.h>

#include <cstdint>

namespace ile::ros {

namespace {

namespace encodings = sensor_msgs::image_encodings;

// Why cv_bridge must not be given the message, or "".
std::string problem_of(const sensor_msgs::Image& message) {
  if (message.width == 0 || message.height == 0)
    return "the image is empty (" + std::to_string(message.width) + "x" + std::to_string(message.height) + ")";
  const int channels = encodings::numChannels(message.encoding), bits = encodings::bitDepth(message.encoding);
  if (channels < 1 || channels > 4 || (bits != 8 && bits != 16 && bits != 32 && bits != 64))
    return "encoding \"" + message.encoding + "\" has " + std::to_string(channels) + " channel(s) of " +
           std::to_string(bits) + " bits";
  const std::uint64_t row = std::uint64_t{message.width} * static_cast<std::uint64_t>(channels) *
                            static_cast<std::uint64_t>(bits / 8);
  if (message.step < row || std::uint64_t{message.step} * message.height != message.data.size())
    return "the image's step (" + std::to_string(message.step) + ") and data (" + std::to_string(message.data.size()) +
           " bytes) do not fit " + std::to_string(message.width) + "x" + std::to_string(message.height) + " " +
           message.encoding;
  return "";
}

const std::string& wanted_encoding(const sensor_msgs::Image& message) {
  return encodings::isMono(message.encoding) ? encodings::MONO8 : encodings::BGR8;
}

// `convert` on a message problem_of found sound, or null and the reason in `problem`.
template <typename Convert>
auto converted(const sensor_msgs::Image& message, std::string& problem, Convert convert) -> decltype(convert()) {
  try {
    problem = problem_of(message);
    if (problem.empty()) return convert();
  } catch (const std::exception& e) {  // cv_bridge::Exception, or an encoding image_encodings does not know
    problem = "encoding \"" + message.encoding + "\" cannot be converted to bgr8 or mono8: " + e.what();
  }
  return {};
}

}  // namespace

cv::Mat image_of(const sensor_msgs::Image& message, std::string& problem) {
  return converted(message, problem, [&] { return cv_bridge::toCvCopy(message, wanted_encoding(message))->image; });
}

cv_bridge::CvImageConstPtr shared_image_of(const sensor_msgs::ImageConstPtr& message, std::string& problem) {
  return converted(*message, problem, [&] { return cv_bridge::toCvShare(message, wanted_encoding(*message)); });
}

}  // namespace ile::ros
