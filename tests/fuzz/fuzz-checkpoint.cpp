// ile::io::read_checkpoint on a sealed HDF5 checkpoint (format ile-checkpoint, version 4), which documents
// std::runtime_error for a missing, truncated, corrupt, foreign or other-version file.
#include "fuzz_common.h"

#include "ile/data/hdf5.h"
#include "ile/io/checkpoint.h"

#include <H5Cpp.h>

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  H5::Exception::dontPrint();
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::filesystem::path file = ile_fuzz::scratch_dir("checkpoint") / "step-000005.h5";
  ile_fuzz::write_hdf5_input(file, data, size, ile::data::hdf5::seal_image);
  try {
    const ile::io::Checkpoint checkpoint = ile::io::read_checkpoint(file);
    ile_fuzz::accepted((checkpoint.variant + ", " + std::to_string(checkpoint.record.steps.size()) +
                        " steps, " + std::to_string(checkpoint.memory.clusters.size()) + " clusters, " +
                        std::to_string(checkpoint.views.size()) + " views").c_str());
  } catch (const std::runtime_error& e) {
    ile_fuzz::expected(e);
  } catch (const H5::Exception& e) {
    std::fprintf(stderr, "==ile-fuzz== read_checkpoint let an H5::Exception out: %s: %s\n", e.getCFuncName(),
                 e.getCDetailMsg());
    std::abort();
  } catch (...) {
    ile_fuzz::report_unexpected("read_checkpoint");
  }
  return 0;
}
