#pragma once
#include <opencv2/core/mat.hpp>
#include <sensor_msgs/Image.h>

#include <string>

namespace ile::ros {

// The image of a sensor_msgs/Image as 8-bit BGR (colour encodings) or gray (mono ones), or an empty Mat and in
// `problem` why not: empty, data that does not fit its size and step (cv_bridge would read past it), or an
// encoding cv_bridge cannot convert.
cv::Mat image_of(const sensor_msgs::Image& message, std::string& problem);

}  // namespace ile::ros
