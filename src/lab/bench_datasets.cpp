#include "bench_commands.h"
#include "bench_support.h"

#include "ile/data/clock.h"
#include "ile/data/image_pack.h"
#include "ile/data/stream.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>

// The image-reading benchmark behind data.pack.
namespace ile::lab {

namespace {

namespace fs = std::filesystem;

struct DataBench {
  fs::path root;
  fs::path pack;
  std::size_t limit = 2000;
  BenchJsonOut out;
};

void bench_data(const DataBench& b) {
  b.out.stage();
  fs::path image_root = b.root;
  if (fs::is_directory(b.root / "core50_128x128")) image_root = b.root / "core50_128x128";
  if (!fs::exists(b.pack)) {
    const auto start = std::chrono::steady_clock::now();
    const std::size_t images = data::write_image_pack(image_root, b.pack);
    std::printf("packed %zu images into %s in %.2f s\n", images, b.pack.string().c_str(), seconds_since(start));
  }
  const auto pack = std::make_shared<const data::ImagePack>(b.pack);
  const std::size_t count = std::min(b.limit == 0 ? pack->size() : b.limit, pack->size());
  // Same images both ways, read in the pack's order: PNG decode from files, then the pack.
  std::size_t pixels_png = 0, pixels_pack = 0;
  auto start = std::chrono::steady_clock::now();
  for (std::size_t i = 0; i < count; ++i) {
    data::Sample sample;
    sample.path = (image_root / pack->paths()[i]).string();
    sample.origin = sample.path;
    pixels_png += data::load_image(sample).total();
  }
  const double png_seconds = seconds_since(start);
  start = std::chrono::steady_clock::now();
  for (std::size_t i = 0; i < count; ++i) {
    data::Sample sample;
    sample.path = pack->paths()[i];
    sample.pack = pack;
    pixels_pack += data::load_image(sample).total();
  }
  const double pack_seconds = seconds_since(start);
  if (pixels_png != pixels_pack) throw std::runtime_error("pack and files disagree on image sizes; re-pack");
  std::printf("| source | images | seconds | images/s |\n|---|---:|---:|---:|\n");
  std::printf("| PNG decode (%s) | %zu | %.3f | %.0f |\n", image_root.string().c_str(), count, png_seconds,
              count / png_seconds);
  std::printf("| pack read (%s) | %zu | %.3f | %.0f |\n", b.pack.string().c_str(), count, pack_seconds,
              count / pack_seconds);
  std::printf("pack / PNG: %.2fx (one thread each, files in the page cache after the first pass)\n",
              png_seconds / pack_seconds);
  b.out.write({{"root", image_root.string()}, {"pack", b.pack.string()}, {"images", count},
               {"png_seconds", png_seconds}, {"pack_seconds", pack_seconds}, {"pack_speedup", png_seconds / pack_seconds}},
              "data");
}

}  // namespace

void add_data_benchmark(CLI::App& bench) {
  auto* data_bench = bench.add_subcommand("data", "images/s of PNG decode against reading an `ile data pack`");
  auto d = std::make_shared<DataBench>();
  data_bench->add_option("--root", d->root, "image folder (a CORe50 root is read from its core50_128x128/)")
      ->required();
  data_bench->add_option("--pack", d->pack, "pack of that folder; written first if it does not exist")->required();
  data_bench->add_option("--limit", d->limit, "images to read each way (0 = all)")->capture_default_str();
  d->out.add_options(*data_bench);
  data_bench->callback([d] { bench_data(*d); });
}

}  // namespace ile::lab
