#!/usr/bin/python3
"""Where one training step of a torchvision CNN spends its time on this CPU, and how close it runs to the
machine's own limits: torch.profiler's per-operator self time with FLOP counts, against the GEMM throughput
and the memory copy bandwidth measured in the same run. ILE and PyTorch eager run the same LibTorch kernels,
so this bounds ILE's phase 2 (README, Performance).

Usage (Debian's python3-torch, same allocator settings as ile):
  MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=1073741824 MALLOC_MMAP_MAX_=0 \\
    /usr/bin/python3 scripts/profile_step.py --arch mobilenet_v2 --size 128 --batch 32 --threads 2
"""
import argparse
import collections
import time

import torch
import torch.nn.functional as F
import torchvision
from torch.profiler import ProfilerActivity, profile


def best_seconds(fn, repeats):
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def convolution_kind(weight_shape):
    out_channels, in_per_group, kh, _ = weight_shape
    if in_per_group == 1 and kh > 1:
        return "depthwise"
    return "pointwise 1x1" if kh == 1 else "full (stem)"


def print_convolution_kinds(prof, steps, gemm):
    """Forward and backward time and GFLOP/s per kind of convolution, from the recorded weight shapes."""
    kinds = collections.defaultdict(lambda: [0.0, 0.0, 0.0])  # forward s, backward s, forward flops
    for event in prof.key_averages(group_by_input_shape=True):
        # The profiler counts FLOPs on aten::conv2d, around mkldnn_convolution.
        if event.key == "aten::conv2d" and len(event.input_shapes) > 1 and len(event.input_shapes[1]) == 4:
            kind = kinds[convolution_kind(event.input_shapes[1])]
            kind[0] += event.cpu_time_total / 1e6 / steps
            kind[2] += (event.flops or 0) / steps
        elif event.key == "aten::convolution_backward" and len(event.input_shapes) > 2 and len(event.input_shapes[2]) == 4:
            kinds[convolution_kind(event.input_shapes[2])][1] += event.cpu_time_total / 1e6 / steps
    print("| convolutions | forward ms | forward GFLOP/s | backward ms | backward GFLOP/s (2x forward FLOPs) |")
    print("|---|---:|---:|---:|---:|")
    kinds["all"] = [sum(kind[i] for kind in kinds.values()) for i in range(3)]
    for name, (forward, backward, flops) in sorted(kinds.items()):
        print(f"| {name} | {forward * 1e3:.1f} | {flops / forward / 1e9:.1f} ({flops / forward / 1e9 / gemm:.0%} of GEMM) | "
              f"{backward * 1e3:.1f} | {2 * flops / backward / 1e9:.1f} |")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arch", default="mobilenet_v2")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=5, help="profiled training steps")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    torch.manual_seed(0)

    n = 2048
    a, b = torch.randn(n, n), torch.randn(n, n)
    gemm = 2 * n**3 / best_seconds(lambda: torch.mm(a, b), 3) / 1e9
    big = torch.randn(64 * 2**20 // 4)
    copy = 2 * big.numel() * 4 / best_seconds(lambda: big.clone(), 5) / 1e9

    model = getattr(torchvision.models, args.arch)(num_classes=50).to(memory_format=torch.channels_last).train()
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-4, momentum=0.9)
    x = torch.randn(args.batch, 3, args.size, args.size).contiguous(memory_format=torch.channels_last)
    y = torch.randint(0, 50, (args.batch,))

    def step():
        optimizer.zero_grad()
        F.cross_entropy(model(x), y).backward()
        optimizer.step()

    norm_bytes = [0]  # BatchNorm input bytes of one forward pass

    def count(_module, inputs, _output):
        norm_bytes[0] += inputs[0].numel() * inputs[0].element_size()

    hooks = [m.register_forward_hook(count) for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    step()
    for hook in hooks:
        hook.remove()
    step()
    with profile(activities=[ProfilerActivity.CPU], with_flops=True, record_shapes=True) as prof:
        start = time.perf_counter()
        for _ in range(args.steps):
            step()
        wall = (time.perf_counter() - start) / args.steps

    groups = collections.defaultdict(float)  # self seconds per step
    for event in prof.key_averages():
        if event.key.startswith("aten::") and event.self_cpu_time_total > 0:
            groups[event.key] += event.self_cpu_time_total / 1e6 / args.steps
    total = sum(groups.values())
    pass_seconds = 2 * norm_bytes[0] / (copy * 1e9)  # one read and one write of every BatchNorm input

    print(f"{args.arch} training step at {args.size} px, batch {args.batch}, {args.threads} thread(s), channels_last")
    print(f"step {wall * 1e3:.1f} ms = {args.batch / wall:.1f} img/s; this CPU: GEMM {gemm:.1f} GFLOP/s "
          f"({n}^3), memory copy {copy:.1f} GB/s (64 MiB)")
    print("| operator (self time) | ms per step | share |")
    print("|---|---:|---:|")
    for name, seconds in sorted(groups.items(), key=lambda item: -item[1]):
        if seconds / total >= 0.01:
            print(f"| {name} | {seconds * 1e3:.1f} | {seconds / total:.0%} |")
    print_convolution_kinds(prof, args.steps, gemm)
    print(f"BatchNorm inputs: {norm_bytes[0] / 2**20:.0f} MiB per forward; one read + write pass over them at the "
          f"copy bandwidth takes {pass_seconds * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
