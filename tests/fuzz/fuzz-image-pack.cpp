// ile::data::ImagePack (an HDF5 file of images, written by `ile data pack`): opens the input as a pack and reads
// every image in it, by index and by path.
#include "fuzz_common.h"

#include "ile/data/error.h"
#include "ile/data/hdf5.h"
#include "ile/data/image_pack.h"

#include <H5Cpp.h>

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  H5::Exception::dontPrint();
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::filesystem::path file = ile_fuzz::scratch_dir("image-pack") / "pack.h5";
  ile_fuzz::write_hdf5_input(file, data, size, ile::data::hdf5::seal_image);
  try {
    const ile::data::ImagePack pack(file);
    for (std::size_t i = 0; i < pack.size(); ++i) {
      const cv::Mat by_index = pack.read(i);
      const cv::Mat by_path = pack.read(pack.paths()[i]);
      (void)by_index;
      (void)by_path;
    }
    ile_fuzz::accepted((std::to_string(pack.size()) + " images").c_str());
  } catch (const ile::data::InputError& e) {
    ile_fuzz::expected(e);
  } catch (const H5::Exception& e) {
    std::fprintf(stderr, "==ile-fuzz== ImagePack let an H5::Exception out: %s: %s\n", e.getCFuncName(),
                 e.getCDetailMsg());
    std::abort();
  } catch (...) {
    ile_fuzz::report_unexpected("ImagePack");
  }
  return 0;
}
