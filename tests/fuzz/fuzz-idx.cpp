// ile::data::read_idx_pair on an images/labels pair of IDX files (gzip or plain). The first two input bytes,
// big-endian, give the images file's length (modulo what is left + 1); the images file is what follows, the
// labels file the rest.
#include "fuzz_common.h"

#include "ile/data/error.h"
#include "ile/data/fashion_mnist.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::size_t split = 0;
  if (size >= 2) {
    split = (std::size_t{data[0]} << 8 | data[1]) % (size - 2 + 1);
    data += 2;
    size -= 2;
  } else {
    size = 0;
  }
  const std::filesystem::path& dir = ile_fuzz::scratch_dir("idx");
  const std::filesystem::path images = dir / "train-images-idx3-ubyte", labels = dir / "train-labels-idx1-ubyte";
  ile_fuzz::write_file(images, data, split);
  ile_fuzz::write_file(labels, data + split, size - split);
  try {
    const ile::data::IdxImages idx = ile::data::read_idx_pair(images, labels);
    ile_fuzz::accepted((std::to_string(idx.images.size()) + " images").c_str());
  } catch (const ile::data::InputError& e) {
    ile_fuzz::expected(e);
  } catch (...) {
    ile_fuzz::report_unexpected("read_idx_pair");
  }
  return 0;
}
