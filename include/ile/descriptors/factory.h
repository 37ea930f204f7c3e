#pragma once
#include "ile/descriptors/descriptor.h"
#include "ile/descriptors/encoder_descriptor.h"

#include <filesystem>
#include <memory>
#include <string>

namespace ile::descriptors {

struct DescriptorConfig {
  std::string kind = "hog";          // raw | hc_rgb | hog | bow_orb | mobilenet_v2 | resnet50 | vgg16
  int size = 0;                      // static kinds: resize side; 0 = the kind's default (raw: as stored)
  std::filesystem::path vocabulary;  // bow_orb only: file written by `ile vocab build`
  EncoderConfig encoder;             // the CNN kinds
};

const std::vector<std::string>& descriptor_kinds();

// Throws std::invalid_argument for an unknown kind or a missing vocabulary.
std::unique_ptr<Descriptor> make_descriptor(const DescriptorConfig& config);

}  // namespace ile::descriptors
