#include "ile/lab/synth_core50.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <exception>
#include <fstream>
#include <mutex>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace ile::lab {
namespace {

namespace fs = std::filesystem;

constexpr int kObjectsPerCategory = 5;
constexpr int kMaxObjects = 50;  // CORe50's objects: 10 categories, one shape family each
const char* const kCategoryNames[] = {"plug_adapter", "mobile_phone",  "scissors", "light_bulb",
                                      "can",          "glasses",       "ball",     "marker",
                                      "cup",          "remote_control"};
constexpr int kTestSessions[] = {3, 7, 10};
constexpr int kShift = 4;  // fractional bits of drawing coordinates, for smooth sub-pixel motion
constexpr double kTau = 2 * CV_PI;

struct View {  // one object in one session: `frames` consecutive images
  int object;
  int session;
};

struct Plan {
  std::vector<int> train_sessions;
  std::vector<int> test_sessions;
  std::vector<std::vector<View>> batches;
};

// splitmix64: independent, well-spread seeds for each session and view from the one configured seed.
std::uint64_t mix(std::uint64_t seed, std::uint64_t key) {
  std::uint64_t z = seed + 0x9E3779B97F4A7C15ull * (key + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

// Keys of the random streams derived from the seed; their ranges do not overlap.
constexpr std::uint64_t kLineShuffleKey = 0;
std::uint64_t session_key(int session) { return static_cast<std::uint64_t>(session); }  // 1..99
std::uint64_t view_key(const View& view) {  // 1101..6099
  return 1000 + 100 * static_cast<std::uint64_t>(view.object) + static_cast<std::uint64_t>(view.session);
}

// Uses the engine's raw output only: std::shuffle and the std distributions differ between standard
// libraries, and the same seed should give the same data everywhere.
class Random {
 public:
  explicit Random(std::uint64_t seed) : engine_(seed) {}
  double uniform(double low, double high) { return low + (high - low) * double(engine_() >> 11) * 0x1.0p-53; }
  template <typename T>
  void shuffle(std::vector<T>& items) {  // Fisher-Yates
    for (std::size_t i = items.size(); i > 1; --i) std::swap(items[i - 1], items[engine_() % i]);
  }

 private:
  std::mt19937_64 engine_;
};

void require(bool valid, const std::string& message) {
  if (!valid) throw std::invalid_argument(message);
}

int category_of(int object) { return (object - 1) / kObjectsPerCategory; }
bool first_of_category(int object) { return (object - 1) % kObjectsPerCategory == 0; }

Plan make_plan(const SynthCore50Config& config) {
  require(!config.out.empty(), "--out must name the folder to write into");
  require(config.objects >= 1 && config.objects <= kMaxObjects,
          "--objects must be between 1 and 50 (CORe50's objects), got " + std::to_string(config.objects));
  require(config.sessions >= 3 && config.sessions <= 99,
          "--sessions must be between 3 (session 3 is the first test session) and 99, got " +
              std::to_string(config.sessions));
  require(config.frames >= 1 && config.frames <= 1000,
          "--frames must be between 1 and 1000 (file names have three frame digits), got " +
              std::to_string(config.frames));
  require(config.size >= 16, "--size must be at least 16 pixels, got " + std::to_string(config.size));

  Plan plan;
  for (int session = 1; session <= config.sessions; ++session) {
    const bool test =
        std::find(std::begin(kTestSessions), std::end(kTestSessions), session) != std::end(kTestSessions);
    (test ? plan.test_sessions : plan.train_sessions).push_back(session);
  }
  // Batch 0 shows one object of every category in the first training session, as NICv2's first batch does.
  const int first_session = plan.train_sessions.front();
  std::vector<View> first_batch;
  std::vector<View> rest;
  for (int object = 1; object <= config.objects; ++object) {
    for (int session : plan.train_sessions) {
      (session == first_session && first_of_category(object) ? first_batch : rest)
          .push_back({object, session});
    }
  }
  const int max_batches = 1 + static_cast<int>(rest.size());
  require(config.batches >= 2 && config.batches <= max_batches,
          "--batches must be between 2 and " + std::to_string(max_batches) +
              " (batch 0 plus at most one batch per other (object, training session) pair), got " +
              std::to_string(config.batches));

  Random random(config.seed);
  random.shuffle(rest);
  plan.batches.push_back(std::move(first_batch));
  const std::size_t groups = static_cast<std::size_t>(config.batches - 1);
  for (std::size_t group = 0; group < groups; ++group) {  // contiguous, near-equal, never empty
    plan.batches.emplace_back(rest.begin() + group * rest.size() / groups,
                              rest.begin() + (group + 1) * rest.size() / groups);
  }
  return plan;
}

std::string image_path(int object, int session, int frame) {
  char name[64];
  std::snprintf(name, sizeof name, "s%d/o%d/C_%02d_%02d_%03d.png", session, object, session, object, frame);
  return name;
}

std::string filelist_line(int object, int session, int frame) {
  return image_path(object, session, frame) + " " + std::to_string(object - 1) + "\n";
}

void write_text(const fs::path& file, const std::string& text) {
  std::ofstream out(file, std::ios::binary);  // binary: LF line ends on every platform
  out << text;
  out.close();
  if (!out) throw std::runtime_error("cannot write " + file.string());
}

std::string join(const std::vector<std::string>& lines) {
  std::string text;
  for (const std::string& line : lines) text += line;
  return text;
}

cv::Point fixed_point(double x, double y) { return {cvRound(x * (1 << kShift)), cvRound(y * (1 << kShift))}; }
int fixed_length(double length) { return cvRound(length * (1 << kShift)); }

cv::Scalar colour_from_hsv(double hue, double saturation, double value) {  // OpenCV ranges: hue 0-179
  cv::Mat pixel(1, 1, CV_8UC3, cv::Scalar(std::fmod(hue, 180.0), saturation, value));
  cv::cvtColor(pixel, pixel, cv::COLOR_HSV2BGR);
  const cv::Vec3b bgr = pixel.at<cv::Vec3b>(0, 0);
  return cv::Scalar(bgr[0], bgr[1], bgr[2]);
}

// Corners of a regular polygon pointing up; with `inner` < 1 every other corner is pulled in, making a star.
std::vector<cv::Point> regular_polygon(double cx, double cy, double radius, int corners, double inner = 1) {
  const int points = inner < 1 ? 2 * corners : corners;
  std::vector<cv::Point> polygon;
  for (int i = 0; i < points; ++i) {
    const double angle = -CV_PI / 2 + kTau * i / points;
    const double r = i % 2 == 1 && inner < 1 ? radius * inner : radius;
    polygon.push_back(fixed_point(cx + r * std::cos(angle), cy + r * std::sin(angle)));
  }
  return polygon;
}

std::vector<cv::Point> box(double left, double top, double right, double bottom) {
  return {fixed_point(left, top), fixed_point(right, top), fixed_point(right, bottom),
          fixed_point(left, bottom)};
}

// The object's outline, upright and centred: one distinct shape family per category.
cv::Mat silhouette(int category, int side) {
  cv::Mat mask = cv::Mat::zeros(side, side, CV_8UC1);
  const double c = side / 2.0;
  const double r = side * 0.3;
  const cv::Scalar on(255);
  const auto fill = [&](const std::vector<cv::Point>& polygon) {
    cv::fillPoly(mask, std::vector<std::vector<cv::Point>>{polygon}, on, cv::LINE_AA, kShift);
  };
  switch (category) {
    case 0:  // disc
      cv::circle(mask, fixed_point(c, c), fixed_length(r), on, cv::FILLED, cv::LINE_AA, kShift);
      break;
    case 1:  // rectangle
      fill(box(c - 0.85 * r, c - 0.55 * r, c + 0.85 * r, c + 0.55 * r));
      break;
    case 2:
      fill(regular_polygon(c, c + 0.15 * r, 1.1 * r, 3));
      break;
    case 3:
      fill(regular_polygon(c, c, 1.1 * r, 5, 0.45));
      break;
    case 4:  // ring
      cv::circle(mask, fixed_point(c, c), fixed_length(r), on, cv::FILLED, cv::LINE_AA, kShift);
      cv::circle(mask, fixed_point(c, c), fixed_length(0.5 * r), cv::Scalar(0), cv::FILLED, cv::LINE_AA,
                 kShift);
      break;
    case 5:  // cross, drawn as two bars: fillPoly would leave their overlap empty
      fill(box(c - r, c - 0.3 * r, c + r, c + 0.3 * r));
      fill(box(c - 0.3 * r, c - r, c + 0.3 * r, c + r));
      break;
    case 6:
      cv::ellipse(mask, fixed_point(c, c), cv::Size(fixed_length(r), fixed_length(0.55 * r)), 0, 0, 360, on,
                  cv::FILLED, cv::LINE_AA, kShift);
      break;
    case 7:
      fill(regular_polygon(c, c, r, 6));
      break;
    case 8:  // capsule: a thick line has round ends
      cv::line(mask, fixed_point(c - 0.55 * r, c), fixed_point(c + 0.55 * r, c), on, cvRound(0.9 * r),
               cv::LINE_AA, kShift);
      break;
    default:  // L-shape
      fill({fixed_point(c - 0.7 * r, c - r), fixed_point(c - 0.1 * r, c - r),
            fixed_point(c - 0.1 * r, c + 0.4 * r), fixed_point(c + 0.8 * r, c + 0.4 * r),
            fixed_point(c + 0.8 * r, c + r), fixed_point(c - 0.7 * r, c + r)});
      break;
  }
  return mask;
}

// The object's surface: the five objects of a category differ in colour and pattern.
cv::Mat surface(int category, int variant, int side) {
  const double hue = category * 17 + variant * 36;
  const cv::Scalar main = colour_from_hsv(hue, 210, 230);
  const cv::Scalar accent = colour_from_hsv(hue + 90, 190, 110);
  cv::Mat colour(side, side, CV_8UC3, main);
  const int period = std::max(4, side / 8);
  const double c = side / 2.0;
  switch (variant) {
    case 0:  // a band across the middle
      cv::rectangle(colour, cv::Rect(0, cvRound(c - period / 2.0), side, period), accent, cv::FILLED);
      break;
    case 1:  // diagonal stripes
      for (int x = -side; x < side; x += period) {
        cv::line(colour, {x, 0}, {x + side, side}, accent, std::max(1, period / 3), cv::LINE_AA);
      }
      break;
    case 2:  // dots
      for (int y = period / 2; y < side; y += period) {
        for (int x = period / 2; x < side; x += period) {
          cv::circle(colour, fixed_point(x, y), fixed_length(period / 4.0), accent, cv::FILLED, cv::LINE_AA,
                     kShift);
        }
      }
      break;
    case 3:  // checks
      for (int y = 0; y < side; y += period) {
        for (int x = (y / period) % 2 * period; x < side; x += 2 * period) {
          cv::rectangle(colour, cv::Rect(x, y, period, period), accent, cv::FILLED);
        }
      }
      break;
    default:  // two halves
      cv::rectangle(colour, cv::Rect(cvRound(c), 0, side - cvRound(c), side), accent, cv::FILLED);
      break;
  }
  // A dark spot off the centre makes the rotation of round and symmetric shapes visible.
  cv::circle(colour, fixed_point(c + 0.16 * side, c - 0.12 * side), fixed_length(std::max(1.5, side / 20.0)),
             accent * 0.4, cv::FILLED, cv::LINE_AA, kShift);
  return colour;
}

// BGRA: the surface with the silhouette as alpha, so that one warp moves both.
cv::Mat object_sprite(int object, int side) {
  std::vector<cv::Mat> planes;
  cv::split(surface(category_of(object), (object - 1) % kObjectsPerCategory, side), planes);
  planes.push_back(silhouette(category_of(object), side));
  cv::Mat sprite;
  cv::merge(planes, sprite);
  return sprite;
}

struct SessionLook {
  cv::Mat background;  // larger than a frame, so the camera can sway over it
  double gain = 1;     // contrast, applied to the whole frame
  double bias = 0;     // brightness
};

// Each session is a place: its own background texture, light direction and exposure.
SessionLook session_look(int session, int side, std::uint64_t seed) {
  Random random(mix(seed, session_key(session)));
  const double hue = random.uniform(0, 180);
  const cv::Scalar first = colour_from_hsv(hue, random.uniform(40, 140), random.uniform(90, 210));
  const cv::Scalar second =
      colour_from_hsv(hue + random.uniform(15, 60), random.uniform(40, 160), random.uniform(60, 230));
  cv::Mat background(side, side, CV_8UC3, first);
  const int period = std::max(4, cvRound(side / random.uniform(4, 9)));
  switch ((session - 1) % 6) {
    case 0:  // gradient, as a wall under a lamp
      for (int y = 0; y < side; ++y) {
        background.row(y).setTo(first + (second - first) * (double(y) / (side - 1)));
      }
      break;
    case 1:  // soft horizontal stripes, as shelves or blinds
      for (int y = 0; y < side; y += period) {
        cv::rectangle(background, cv::Rect(0, y, side, period / 2), second, cv::FILLED);
      }
      cv::GaussianBlur(background, background, cv::Size(0, 0), period / 6.0);
      break;
    case 2:  // tiles
      for (int y = 0; y < side; y += period) {
        for (int x = (y / period) % 2 * period; x < side; x += 2 * period) {
          cv::rectangle(background, cv::Rect(x, y, period, period), second, cv::FILLED);
        }
      }
      break;
    case 3: {  // blotches, as foliage or a cluttered room: a coarse random grid blown up smoothly
      cv::Mat coarse(6, 6, CV_8UC3);
      for (int y = 0; y < coarse.rows; ++y) {
        for (int x = 0; x < coarse.cols; ++x) {
          const cv::Scalar blend = first + (second - first) * random.uniform(0, 1);
          coarse.at<cv::Vec3b>(y, x) =
              cv::Vec3b(cv::saturate_cast<uchar>(blend[0]), cv::saturate_cast<uchar>(blend[1]),
                        cv::saturate_cast<uchar>(blend[2]));
        }
      }
      cv::resize(coarse, background, background.size(), 0, 0, cv::INTER_CUBIC);
      break;
    }
    case 4:  // diagonal stripes
      for (int x = -side; x < side; x += period) {
        cv::line(background, {x, side}, {x + side, 0}, second, std::max(1, period / 3), cv::LINE_AA);
      }
      break;
    default:  // scattered disks
      for (int i = 0; i < 14; ++i) {
        const cv::Point centre = fixed_point(random.uniform(0, side), random.uniform(0, side));
        const cv::Scalar colour = first + (second - first) * random.uniform(0.3, 1.3);
        cv::circle(background, centre, fixed_length(random.uniform(0.5, 1.5) * period), colour, cv::FILLED,
                   cv::LINE_AA, kShift);
      }
      break;
  }
  // Light from one side: brightness ramps across the background by up to +-20 %.
  const double direction = random.uniform(0, kTau);
  const double strength = random.uniform(0.05, 0.2) / side;
  for (int y = 0; y < side; ++y) {
    uchar* pixel = background.ptr<uchar>(y);
    for (int x = 0; x < side; ++x) {
      const double factor =
          1 + strength * ((x - side / 2.0) * std::cos(direction) + (y - side / 2.0) * std::sin(direction));
      for (int channel = 0; channel < 3; ++channel, ++pixel) {
        *pixel = cv::saturate_cast<uchar>(*pixel * factor);
      }
    }
  }
  SessionLook look;
  look.background = background;
  look.gain = random.uniform(0.75, 1.25);
  look.bias = random.uniform(-25, 25);
  return look;
}

// How the hand moves the object through one view, and how the camera sways: smooth in the frame number.
struct Motion {
  double start_angle;
  double spin;  // degrees over the whole view
  double phases[6];
};

Motion view_motion(const View& view, std::uint64_t seed) {
  Random random(mix(seed, view_key(view)));
  Motion motion{};
  motion.start_angle = random.uniform(0, 360);
  motion.spin = random.uniform(60, 180) * (random.uniform(0, 1) < 0.5 ? -1 : 1);
  for (double& phase : motion.phases) phase = random.uniform(0, 1);
  return motion;
}

// Alpha-blends the BGRA sprite over the background into `frame`.
void composite(const cv::Mat& background, const cv::Mat& sprite, cv::Mat& frame) {
  for (int y = 0; y < frame.rows; ++y) {
    const uchar* under = background.ptr<uchar>(y);
    const uchar* over = sprite.ptr<uchar>(y);
    uchar* out = frame.ptr<uchar>(y);
    for (int x = 0; x < frame.cols; ++x, under += 3, over += 4, out += 3) {
      const int alpha = over[3];
      for (int channel = 0; channel < 3; ++channel) {
        out[channel] =
            static_cast<uchar>((over[channel] * alpha + under[channel] * (255 - alpha) + 127) / 255);
      }
    }
  }
}

// zlib level 1: these flat drawings compress well enough, and writing is what synthesis spends its time on.
void write_png(const cv::Mat& bgr, const fs::path& file) {
  if (!cv::imwrite(file.string(), bgr, {cv::IMWRITE_PNG_COMPRESSION, 1}))
    throw std::runtime_error("cannot write " + file.string());
}

void render_view(const SynthCore50Config& config, const View& view, const fs::path& image_root) {
  const int size = config.size;
  const int margin = std::max(2, size / 8);
  const SessionLook look = session_look(view.session, size + 2 * margin, config.seed);
  const cv::Mat sprite = object_sprite(view.object, size);
  const Motion motion = view_motion(view, config.seed);
  const cv::Point2f centre(size / 2.0f, size / 2.0f);
  cv::Mat moved;
  cv::Mat frame(size, size, CV_8UC3);
  for (int index = 0; index < config.frames; ++index) {
    const double t = config.frames > 1 ? double(index) / (config.frames - 1) : 0.0;
    const double* phase = motion.phases;
    const double angle = motion.start_angle + motion.spin * t + 25 * std::sin(kTau * (1.3 * t + phase[0]));
    const double scale = 0.85 + 0.15 * std::sin(kTau * (0.9 * t + phase[1]));
    cv::Mat pose = cv::getRotationMatrix2D(centre, angle, scale);
    pose.at<double>(0, 2) += 0.12 * size * std::sin(kTau * (0.7 * t + phase[2]));
    pose.at<double>(1, 2) += 0.12 * size * std::sin(kTau * (0.5 * t + phase[3]));
    cv::warpAffine(sprite, moved, pose, frame.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT,
                   cv::Scalar::all(0));

    const int camera_x = cvRound(margin * (1 + 0.8 * std::sin(kTau * (0.4 * t + phase[4]))));
    const int camera_y = cvRound(margin * (1 + 0.8 * std::sin(kTau * (0.3 * t + phase[5]))));
    composite(look.background(cv::Rect(camera_x, camera_y, size, size)), moved, frame);
    frame.convertTo(frame, -1, look.gain, look.bias);

    write_png(frame, image_root / image_path(view.object, view.session, index));
  }
}

// Renders every view on all cores; `progress` hears (images written, images in all) after each view.
void render_views(const SynthCore50Config& config, const fs::path& image_root,
                  const data::Progress& progress) {
  std::vector<View> views;
  for (int session = 1; session <= config.sessions; ++session) {
    for (int object = 1; object <= config.objects; ++object) {
      fs::create_directories(image_root / ("s" + std::to_string(session)) / ("o" + std::to_string(object)));
      views.push_back({object, session});
    }
  }
  const std::size_t total = views.size() * static_cast<std::size_t>(config.frames);
  std::atomic<std::size_t> next_view{0};
  std::atomic<bool> failed{false};
  std::mutex report_mutex;  // guards `written`, `error` and calls to `progress`
  std::size_t written = 0;
  std::exception_ptr error;
  const auto work = [&] {
    try {
      for (std::size_t view = next_view++; view < views.size() && !failed; view = next_view++) {
        render_view(config, views[view], image_root);
        const std::lock_guard<std::mutex> lock(report_mutex);
        written += static_cast<std::size_t>(config.frames);
        if (progress) progress(written, total);
      }
    } catch (...) {
      const std::lock_guard<std::mutex> lock(report_mutex);
      if (!error) error = std::current_exception();
      failed = true;
    }
  };

  const std::size_t workers =
      std::min<std::size_t>(std::max(1u, std::thread::hardware_concurrency()), views.size());
  std::vector<std::thread> helpers;
  try {
    while (helpers.size() + 1 < workers) helpers.emplace_back(work);
  } catch (...) {
    failed = true;
    for (std::thread& helper : helpers) helper.join();
    throw;
  }
  work();  // the calling thread is a worker too
  for (std::thread& helper : helpers) helper.join();
  if (error) std::rethrow_exception(error);
}

}  // namespace

SynthCore50Summary synth_core50(const SynthCore50Config& config,
                                const data::Progress& progress) {
  const Plan plan = make_plan(config);
  render_views(config, config.out / "core50_128x128", progress);  // the root name readers look for, any size

  std::string class_names;
  for (int object = 1; object <= config.objects; ++object) {
    class_names += std::string("synthetic_") + kCategoryNames[category_of(object)] +
                   std::to_string((object - 1) % kObjectsPerCategory + 1) + "\n";
  }
  write_text(config.out / "core50_class_names.txt", class_names);

  SynthCore50Summary summary;
  summary.images = static_cast<std::size_t>(config.objects) * config.sessions * config.frames;
  summary.filelists =
      config.out / "batches_filelists" / ("NIC_v2_" + std::to_string(config.batches)) / "run0";
  fs::create_directories(summary.filelists);

  // Lines inside a batch are shuffled, as in the official lists.
  Random random(mix(config.seed, kLineShuffleKey));
  const std::size_t digits = std::max<std::size_t>(2, std::to_string(config.batches - 1).size());
  for (std::size_t batch = 0; batch < plan.batches.size(); ++batch) {
    std::vector<std::string> lines;
    for (const View& view : plan.batches[batch]) {
      for (int frame = 0; frame < config.frames; ++frame) {
        lines.push_back(filelist_line(view.object, view.session, frame));
      }
    }
    random.shuffle(lines);
    summary.train_lines += lines.size();
    std::string number = std::to_string(batch);
    number.insert(0, digits - number.size(), '0');
    write_text(summary.filelists / ("train_batch_" + number + "_filelist.txt"), join(lines));
  }

  std::vector<std::string> test_lines;
  for (int session : plan.test_sessions) {
    for (int object = 1; object <= config.objects; ++object) {
      for (int frame = 0; frame < config.frames; ++frame) {
        test_lines.push_back(filelist_line(object, session, frame));
      }
    }
  }
  summary.test_lines = test_lines.size();
  write_text(summary.filelists / "test_filelist.txt", join(test_lines));
  return summary;
}

}  // namespace ile::lab
