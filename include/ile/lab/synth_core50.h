#pragma once
#include "ile/data/progress.h"

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <functional>

namespace ile::lab {

// Synthetic data in CORe50's layout, for smoke and speed runs at full scale where the real images are absent.
// Not CORe50: anything measured on it says so.
struct SynthCore50Config {
  std::filesystem::path out;
  int objects = 50;    // o1..oN; category = (object - 1) / 5, as in CORe50
  int sessions = 11;   // s1..sN; s3, s7 and s10 (those that exist) are the test sessions
  int frames = 300;    // per object and session, C_SS_OO_FFF.png with FFF from 000
  int size = 128;      // image side in pixels
  int batches = 79;    // NICv2-style training batches written to batches_filelists/NIC_v2_<batches>/run0
  std::uint64_t seed = 0;
};

struct SynthCore50Summary {
  std::size_t images = 0;
  std::size_t train_lines = 0;
  std::size_t test_lines = 0;
  std::filesystem::path filelists;  // the run0 folder written
};

// Writes out/core50_128x128/sS/oO/C_SS_OO_FFF.png, out/core50_class_names.txt and the filelists
// out/batches_filelists/NIC_v2_<batches>/run0/train_batch_XX_filelist.txt + test_filelist.txt.
// Batch 0 holds one object per category (o1, o6, ...) from the first training session; the other
// (object, training session) pairs are shuffled by `seed` and dealt into the remaining batches, whole.
// `progress` is called with (images written, images in all).
SynthCore50Summary synth_core50(const SynthCore50Config& config,
                                const data::Progress& progress = {});

}  // namespace ile::lab
