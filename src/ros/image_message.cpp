#include "image_message.h"

#include <cv_bridge/cv_bridge.h>
#include <sensor_msgs/image_encodings.h>

#include <cstdint>

namespace ile::ros {

cv::Mat image_of(const sensor_msgs::Image& message, std::string& problem) {
  namespace encodings = sensor_msgs::image_encodings;
  try {
    if (message.width == 0 || message.height == 0) {
      problem = "the image is empty (" + std::to_string(message.width) + "x" + std::to_string(message.height) + ")";
      return {};
    }
    const int channels = encodings::numChannels(message.encoding), bits = encodings::bitDepth(message.encoding);
    if (channels < 1 || channels > 4 || (bits != 8 && bits != 16 && bits != 32 && bits != 64)) {
      problem = "encoding \"" + message.encoding + "\" has " + std::to_string(channels) + " channel(s) of " +
                std::to_string(bits) + " bits";
      return {};
    }
    const std::uint64_t row = std::uint64_t{message.width} * static_cast<std::uint64_t>(channels) *
                              static_cast<std::uint64_t>(bits / 8);
    if (message.step < row || std::uint64_t{message.step} * message.height != message.data.size()) {
      problem = "the image's step (" + std::to_string(message.step) + ") and data (" +
                std::to_string(message.data.size()) + " bytes) do not fit " + std::to_string(message.width) + "x" +
                std::to_string(message.height) + " " + message.encoding;
      return {};
    }
    const bool gray = encodings::isMono(message.encoding);
    return cv_bridge::toCvCopy(message, gray ? encodings::MONO8 : encodings::BGR8)->image;
  } catch (const std::exception& e) {  // cv_bridge::Exception, or an encoding image_encodings does not know
    problem = "encoding \"" + message.encoding + "\" cannot be converted to bgr8 or mono8: " + e.what();
    return {};
  }
}

}  // namespace ile::ros
