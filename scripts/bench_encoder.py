#!/usr/bin/python3
"""The PyTorch side of `ile bench encoder`: torchvision's network timed the way ILE times its own.

Usage: /usr/bin/python3 scripts/bench_encoder.py --arch mobilenet_v2 --size 128 --batch 32 --iterations 5 --threads 2
Prints one JSON object of images per second: eager inference (contiguous and channels_last), TorchScript
optimize_for_inference, and eager SGD training steps (contiguous and channels_last).
"""
import argparse
import json
import os
import time

import torch
import torchvision


def images_per_second(step, batch, iterations):
    step()  # warm-up: allocations, oneDNN primitive creation
    start = time.perf_counter()
    for _ in range(iterations):
        step()
    return batch * iterations / (time.perf_counter() - start)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arch", required=True, choices=["mobilenet_v2", "resnet50", "vgg16"])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--threads", type=int, required=True)
    parser.add_argument("--measures", default="", help="comma-separated names of the figures to take (default: all)")
    args = parser.parse_args()
    wanted = set(filter(None, args.measures.split(",")))

    torch.set_num_threads(args.threads)
    # ile flushes denormals to zero unless ILE_DENORMALS=keep; the comparison uses the same setting.
    torch.set_flush_denormal(os.environ.get("ILE_DENORMALS") != "keep")
    torch.manual_seed(0)
    model = getattr(torchvision.models, args.arch)()
    inputs = torch.rand(args.batch, 3, args.size, args.size)
    labels = torch.randint(0, 1000, (args.batch,))
    results = {}

    def take(name, step):
        if not wanted or name in wanted:
            results[name] = images_per_second(step, args.batch, args.iterations)

    model.eval()
    for layout, name in ((torch.contiguous_format, "eager"), (torch.channels_last, "eager_channels_last")):
        net = model.to(memory_format=layout)
        x = inputs.contiguous(memory_format=layout)
        with torch.inference_mode():
            take(name + "_inference", lambda: net(x))
    model = model.to(memory_format=torch.contiguous_format)
    if not wanted or "torchscript_optimized_inference" in wanted:
        with torch.no_grad():
            scripted = torch.jit.optimize_for_inference(torch.jit.script(model.eval()))
            take("torchscript_optimized_inference", lambda: scripted(inputs))

    for layout, name in ((torch.contiguous_format, "eager"), (torch.channels_last, "eager_channels_last")):
        net = model.to(memory_format=layout).train()
        x = inputs.contiguous(memory_format=layout)
        optimizer = torch.optim.SGD(net.parameters(), lr=1e-3, momentum=0.9)

        def train_step():
            optimizer.zero_grad()
            torch.nn.functional.cross_entropy(net(x), labels).backward()
            optimizer.step()

        take(name + "_train", train_step)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
