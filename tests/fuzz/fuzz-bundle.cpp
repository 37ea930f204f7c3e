// ile::io::read_bundle_manifest on <folder>/manifest.json, then ile::io::verified_bundle_file for every role the
// manifest's "files" names. Both document std::runtime_error. Besides the manifest the folder holds two fixed
// files, so that a seed can name them with their true size and SHA-256 and pass verification:
//   memory.h5    "ile fuzz memory\n"                  16 bytes
//   labels.json  "{\"labels\": [\"mug\", \"cup\"]}\n"  27 bytes
#include "fuzz_common.h"

#include "ile/io/bundle.h"

namespace {

void write_text(const std::filesystem::path& file, const std::string& text) {
  ile_fuzz::write_file(file, reinterpret_cast<const std::uint8_t*>(text.data()), text.size());
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::filesystem::path& bundle = ile_fuzz::scratch_dir("bundle");
  static const bool fixed_files = [&] {
    write_text(bundle / "memory.h5", "ile fuzz memory\n");
    write_text(bundle / "labels.json", "{\"labels\": [\"mug\", \"cup\"]}\n");
    return true;
  }();
  (void)fixed_files;
  ile_fuzz::write_file(bundle / "manifest.json", data, size);
  nlohmann::json manifest;
  try {
    manifest = ile::io::read_bundle_manifest(bundle);
    ile_fuzz::accepted("manifest");
  } catch (const std::runtime_error& e) {
    ile_fuzz::expected(e);
    return 0;
  } catch (...) {
    ile_fuzz::report_unexpected("read_bundle_manifest");
  }
  // A manifest that read_bundle_manifest accepted: every role it names must verify or fail as documented.
  for (const auto& [role, entry] : manifest.at("files").items()) {
    (void)entry;
    try {
      const std::filesystem::path file = ile::io::verified_bundle_file(bundle, manifest, role);
      ile_fuzz::accepted(("files." + role + ": " + file.filename().string()).c_str());
    } catch (const std::runtime_error& e) {
      ile_fuzz::expected(e);
    } catch (...) {
      ile_fuzz::report_unexpected("verified_bundle_file");
    }
  }
  return 0;
}
