// ile::data::manifest_stream on a CSV manifest (header path,label,split,batch[,group]). Next to the CSV lies one
// real image, img.png (1x1 grey PNG), so that rows naming it pass the up-front image checks and the whole stream
// is built; any other path ends in "image not found". Every problem is documented as an InputError.
#include "fuzz_common.h"

#include "ile/data/error.h"
#include "ile/data/manifest.h"

namespace {

constexpr std::uint8_t kPng[] = {
    0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49, 0x48, 0x44, 0x52, 0x00,
    0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x01, 0x08, 0x00, 0x00, 0x00, 0x00, 0x3a, 0x7e, 0x9b, 0x55, 0x00,
    0x00, 0x00, 0x0a, 0x49, 0x44, 0x41, 0x54, 0x78, 0x9c, 0x63, 0x68, 0x00, 0x00, 0x00, 0x82, 0x00, 0x81,
    0x77, 0xcd, 0x72, 0xb6, 0x00, 0x00, 0x00, 0x00, 0x49, 0x45, 0x4e, 0x44, 0xae, 0x42, 0x60, 0x82};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::filesystem::path& dir = ile_fuzz::scratch_dir("manifest");
  static const bool image = (ile_fuzz::write_file(dir / "img.png", kPng, sizeof kPng), true);
  (void)image;
  const std::filesystem::path csv = dir / "manifest.csv";
  ile_fuzz::write_file(csv, data, size);
  try {
    const ile::data::Stream stream = ile::data::manifest_stream(csv);
    ile_fuzz::accepted(stream.description.c_str());
  } catch (const ile::data::InputError& e) {
    ile_fuzz::expected(e);
  } catch (...) {
    ile_fuzz::report_unexpected("manifest_stream");
  }
  return 0;
}
