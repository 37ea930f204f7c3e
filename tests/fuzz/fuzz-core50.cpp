// ile::data::read_core50_list on one CORe50 filelist ("s1/o1/C_01_01_000.png 0" lines). The first input byte
// chooses remapped_labels (its low bit: NC lists renumber labels); the rest is the file.
#include "fuzz_common.h"

#include "ile/data/core50.h"
#include "ile/data/error.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const bool remapped_labels = size > 0 && (data[0] & 1) != 0;
  const std::filesystem::path list = ile_fuzz::scratch_dir("core50") / "train_batch_00_filelist.txt";
  ile_fuzz::write_file(list, size > 0 ? data + 1 : data, size > 0 ? size - 1 : 0);
  try {
    const ile::data::Core50List parsed = ile::data::read_core50_list(list, remapped_labels);
    ile_fuzz::accepted((std::to_string(parsed.lines.size()) + " lines").c_str());
  } catch (const ile::data::InputError& e) {
    ile_fuzz::expected(e);
  } catch (...) {
    ile_fuzz::report_unexpected("read_core50_list");
  }
  return 0;
}
