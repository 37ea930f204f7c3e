#pragma once
// What checkpoints and bundles store alike, on the HDF5 layer of ile/data/hdf5.h (written in memory, then to
// disk atomically). Private to src/io.
#include "ile/data/hdf5.h"
#include "ile/memory/cluster_memory.h"

#include <ATen/core/Tensor.h>

#include <string>
#include <utility>
#include <vector>

namespace ile::io::hdf5 {

using data::hdf5::Reader;
using data::hdf5::translate_errors;
using data::hdf5::Writer;

// The memory's state under `group` (centroids, labels, scores, view_ids, orders, counters, generator);
// shared by checkpoints and bundles. Implemented in checkpoint.cpp.
void write_memory_state(Writer& out, const std::string& group, const memory::MemoryState& state);
memory::MemoryState read_memory_state(const Reader& in, const std::string& group);

// A network's tensors by name (float or int64) under `group`, its arch as the group's attribute; shared by
// checkpoints and bundles. Implemented in checkpoint.cpp.
using NamedTensors = std::vector<std::pair<std::string, at::Tensor>>;
void write_encoder_tensors(Writer& out, const std::string& group, const std::string& arch, const NamedTensors& tensors);
// The arch and the tensors.
std::pair<std::string, NamedTensors> read_encoder_tensors(const Reader& in, const std::string& group);

}  // namespace ile::io::hdf5
