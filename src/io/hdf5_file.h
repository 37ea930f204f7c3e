#pragma once
// What checkpoints and bundles store alike, on the HDF5 layer of ile/data/hdf5.h (written in memory, then to
// disk atomically). Private to src/io.
#include "ile/data/hdf5.h"
#include "ile/learner/view_store.h"
#include "ile/memory/cluster_memory.h"

#include <ATen/core/Tensor.h>

#include <cstdint>

#include <string>
#include <utility>
#include <vector>

namespace ile::descriptors {
class EncoderDescriptor;
}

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
// The encoder's parameters and buffers by name, copied.
NamedTensors encoder_tensors_of(descriptors::EncoderDescriptor& encoder);
void write_encoder_tensors(Writer& out, const std::string& group, const std::string& arch, const NamedTensors& tensors);
// The arch and the tensors.
std::pair<std::string, NamedTensors> read_encoder_tensors(const Reader& in, const std::string& group);

// Stored views (uint8 images and their labels, by id) under `group` with the id counter `next_id`; shared by
// checkpoints and bundles. read_views throws std::runtime_error naming the file on bad shapes or ids.
using Views = std::vector<std::pair<std::uint64_t, learner::ViewStore::View>>;
void write_views(Writer& out, const std::string& group, const Views& views, std::uint64_t next_id);
std::pair<std::uint64_t, Views> read_views(const Reader& in, const std::string& group);

// LibTorch's default CPU generator (a new label's head rows, dropout, flips), as a byte tensor, and back.
at::Tensor torch_generator_state();
void set_torch_generator_state(const at::Tensor& state);
void write_torch_generator(Writer& out, const std::string& dataset, const at::Tensor& state);
at::Tensor read_torch_generator(const Reader& in, const std::string& dataset);

}  // namespace ile::io::hdf5
