#pragma once
#include <cv_bridge/cv_bridge.h>
#include <opencv2/core/mat.hpp>
#include <sensor_msgs/Image.h>

#include <string>

namespace ile::ros {

// The image of a sensor_msgs/Image as 8-bit BGR (colour encodings) or gray (mono ones), a copy of its own, or an
// empty Mat and in `problem` why not: empty, data that does not fit its size and step (cv_bridge would read past
// it), or an encoding cv_bridge cannot convert.
cv::Mat image_of(const sensor_msgs::Image& message, std::string& problem);

// The same without a copy when the message is bgr8 or mono8 already (a camera stream's 640x480 frame copied at
// 30 Hz took 2 ms in one frame of ten here, page faults of the fresh buffer): the image refers to the message's
// data, and the result keeps the message alive. Null and `problem` as above.
cv_bridge::CvImageConstPtr shared_image_of(const sensor_msgs::ImageConstPtr& message, std::string& problem);

}  // namespace ile::ros
