#include "ile/descriptors/factory.h"

#include "ile/descriptors/bow_orb.h"
#include "ile/descriptors/encoder_descriptor.h"
#include "ile/descriptors/hc_rgb.h"
#include "ile/descriptors/hog.h"
#include "ile/descriptors/raw.h"

#include <stdexcept>

namespace ile::descriptors {
namespace {

std::string joined_kinds() {
  std::string joined;
  for (const std::string& kind : descriptor_kinds()) joined += (joined.empty() ? "" : ", ") + kind;
  return joined;
}

}  // namespace

const std::vector<std::string>& descriptor_kinds() {
  static const std::vector<std::string> kinds = {"raw", "hc_rgb", "hog", "bow_orb", "mobilenet_v2", "resnet50", "vgg16"};
  return kinds;
}

std::unique_ptr<Descriptor> make_descriptor(const DescriptorConfig& config) {
  if (config.size < 0) {
    throw std::invalid_argument("descriptor size must be 0 (the kind's default) or positive, got " +
                                std::to_string(config.size));
  }
  if (config.kind == "raw") return std::make_unique<RawDescriptor>(config.size);
  // Colour histograms do not depend on the image size.
  if (config.kind == "hc_rgb") return std::make_unique<HcRgbDescriptor>();
  if (config.kind == "hog") {
    return std::make_unique<HogDescriptor>(config.size > 0 ? config.size : HogDescriptor::kDefaultSide);
  }
  if (config.kind == "bow_orb") {
    if (config.vocabulary.empty()) {
      throw std::invalid_argument(
          "descriptor bow_orb needs a vocabulary file; build one with `ile vocab build` on a separate "
          "dataset and pass its path");
    }
    const int side = config.size > 0 ? config.size : BowOrbDescriptor::kDefaultSide;
    return std::make_unique<BowOrbDescriptor>(OrbVocabulary::load(config.vocabulary), side);
  }
  if (encoders::is_encoder_arch(config.kind)) return std::make_unique<EncoderDescriptor>(config.kind, config.encoder);
  throw std::invalid_argument("unknown descriptor kind '" + config.kind +
                              "'; valid kinds: " + joined_kinds());
}

}  // namespace ile::descriptors
