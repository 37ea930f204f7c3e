#pragma once
#include <string>

namespace ile::encoders {

// The instruction set that oneDNN, which runs LibTorch's convolutions and ILE's inference graph, picked for
// its kernels on this CPU: "avx512_core_bf16", "avx2", ... Kernels of different ISAs sum in different orders, so
// results differ in the last bits between them. DNNL_MAX_CPU_ISA=AVX2 in the environment caps it, which lets an
// AVX-512 machine compute what an AVX2 one does.
std::string onednn_cpu_isa();

}  // namespace ile::encoders
