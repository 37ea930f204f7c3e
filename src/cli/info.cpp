#include "commands.h"
#include "options.h"

#include "ile/encoders/cpu_isa.h"

#include <ATen/Context.h>
#include <ATen/Parallel.h>
#include <opencv2/core/utility.hpp>
#include <torch/version.h>

#include <iostream>
#include <memory>

namespace ile::cli {

void add_info_command(CLI::App& app) {
  auto* info = app.add_subcommand("info", "print versions, threads and the compute libraries in use");
  auto threads = std::make_shared<int>(0);
  add_threads_option(*info, *threads);
  info->callback([threads] {
    const int used = runtime::configure_threads(*threads);
    std::cout << "ile " << ILE_VERSION << '\n'
              << "libtorch " << TORCH_VERSION_MAJOR << '.' << TORCH_VERSION_MINOR << '.' << TORCH_VERSION_PATCH
              << '\n'
              << "compute threads " << used << " (LibTorch intra-op " << at::get_num_threads() << ", inter-op "
              << at::get_num_interop_threads() << ")\n"
              << "blas " << runtime::loaded_blas_library() << '\n'
              << "onednn " << (at::hasMKLDNN() ? "available" : "not available") << ", kernels for "
              << encoders::onednn_cpu_isa() << '\n'
              << "opencv " << CV_VERSION << ", " << cv::getNumThreads() << " thread(s)\n"
              << "allocator " << runtime::allocator_summary() << '\n'
              << "OpenMP wait " << runtime::openmp_wait_summary() << '\n'
              << "denormals " << (runtime::flush_denormals() ? "flushed to zero" : "kept (ILE_DENORMALS=keep)") << '\n';
  });
}

}  // namespace ile::cli
