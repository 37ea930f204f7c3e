#pragma once
#include "ile/data/stream.h"

#include <filesystem>
#include <memory>

namespace ile::data {

// Reads a CSV with header `path,label,split,batch` (optional `group`, columns in any order).
// `path` is relative to the CSV's folder; `split` is train or test; training batches come in increasing
// `batch` order and, inside a batch, in file order; `batch` is ignored on test rows. Images are checked
// to exist and to have a known format up front and decoded lazily. Any problem throws InputError with
// the CSV's path and line. With `pack` (written by write_image_pack from the CSV's folder) images are read
// from the pack instead, and each path must be in it.
Stream manifest_stream(const std::filesystem::path& csv_file, const std::shared_ptr<const ImagePack>& pack = nullptr);

}  // namespace ile::data
