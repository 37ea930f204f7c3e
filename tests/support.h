#pragma once
#include "ile/data/fashion_mnist.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>

// What tests of several stages share.
namespace ile::testing {

// Writes `bytes` to `file` as they are.
inline void write_file(const std::filesystem::path& file, const std::string& bytes) {
  std::ofstream(file, std::ios::binary) << bytes;
}

// Expects `call` to throw E with a message containing `fragment`.
template <typename E, typename F>
void expect_throw_with(F&& call, const std::string& fragment) {
  try {
    call();
    ADD_FAILURE() << "no exception; expected one mentioning '" << fragment << "'";
  } catch (const E& error) {
    EXPECT_NE(std::string(error.what()).find(fragment), std::string::npos) << error.what();
  }
}

// The test images of the small Fashion-MNIST stream the CLI tests run on (20 train and 10 test per class, 5
// classes per batch).
inline std::vector<cv::Mat> small_fashion_mnist_test_images() {
  data::FashionMnistConfig config;
  config.train_per_class = 20;
  config.test_per_class = 10;
  config.classes_per_batch = 5;
  std::vector<cv::Mat> images;
  for (const data::Sample& sample : data::fashion_mnist_stream(config).test) images.push_back(sample.image);
  return images;
}

}  // namespace ile::testing
