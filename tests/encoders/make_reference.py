"""Writes torchvision reference outputs for the LibTorch parity test (tests/encoders/test-parity.cpp).

Usage:
  /usr/bin/python3 tests/encoders/make_reference.py --arch resnet50 --seed 0 --out-dir DIR \
      [--sizes 64 224] [--channels-last-sizes 64]

Writes into DIR:
  weights.pt       the seeded random torchvision network, batch norms calibrated (see calibrate_batch_norm),
                   as an ILE weight file written by scripts/convert_torchvision.py
  reference-S.pt   for each size S, torch.save of {"input": 2 x 3 x S x S ImageNet-normalised images,
                   "logits": the network's output, "embedding": the global pooling output the head consumes}
                   and, for the --channels-last-sizes, "logits_channels_last" and "embedding_channels_last"
                   computed from the input in channels_last: its convolutions round differently (by up to
                   2e-4 in resnet50), so LibTorch's channels_last outputs are compared with these
  gradient-S.pt    for mobilenet_v2 and resnet50, at each --channels-last-sizes S: the gradient with respect
                   to the input (contiguous and channels_last) of sum(embedding * "projection") in train mode
                   (batch statistics), which runs backward through every convolution, BatchNorm and activation
"""

import copy

import argparse
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
import convert_torchvision  # noqa: E402  (found through the path set above)

IMAGENET_MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
IMAGENET_STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
BATCH = 2


def normalised_images(seed, count, size):
    torch.manual_seed(seed)
    return (torch.rand(count, 3, size, size) - IMAGENET_MEAN) / IMAGENET_STD


def calibrate_batch_norm(model, images):
    """Gives every BatchNorm random affine parameters and the running statistics of `images`.

    A fresh network has statistics (0, 1) and affine (1, 0) everywhere, so a batch-norm tensor that failed to
    load would go unnoticed, and mobilenet_v2's random logits would be about 1e-10, far below the tolerance.
    """
    norms = [module for module in model.modules() if isinstance(module, torch.nn.BatchNorm2d)]
    with torch.no_grad():
        for norm in norms:
            norm.weight.uniform_(0.5, 1.5)
            norm.bias.uniform_(-0.25, 0.25)
            norm.reset_running_stats()
            norm.momentum = None  # a cumulative average: the statistics of exactly this batch
        model.train()
        model(images)
    model.eval()


def embedding(arch, model, images):
    """The input of the head's last Linear, computed apart from model.forward."""
    if arch == "mobilenet_v2":
        return F.adaptive_avg_pool2d(model.features(images), 1).flatten(1)
    if arch == "resnet50":
        trunk = torch.nn.Sequential(*list(model.children())[:-1])  # every stage up to and including avgpool
        return trunk(images).flatten(1)
    return model.classifier[:5](torch.flatten(model.avgpool(model.features(images)), 1))  # vgg16: fc7 + ReLU


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arch", required=True, choices=convert_torchvision.ARCHS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out-dir", required=True, type=Path)
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 224], metavar="S")
    parser.add_argument("--channels-last-sizes", type=int, nargs="*", default=[], metavar="S")
    arguments = parser.parse_args()

    model = convert_torchvision.build_model(arguments.arch, arguments.seed)
    calibrate_batch_norm(model, normalised_images(arguments.seed + 2, 8, 64))
    convert_torchvision.write_weights(arguments.arch, model.state_dict(), arguments.out_dir / "weights.pt")
    for size in arguments.sizes:
        images = normalised_images(arguments.seed + 1, BATCH, size)
        with torch.no_grad():
            reference = {"input": images, "logits": model(images),
                         "embedding": embedding(arguments.arch, model, images)}
            if size in arguments.channels_last_sizes:
                channels_last = images.contiguous(memory_format=torch.channels_last)
                reference["logits_channels_last"] = model(channels_last)
                reference["embedding_channels_last"] = embedding(arguments.arch, model, channels_last)
        torch.save(reference, arguments.out_dir / f"reference-{size}.pt")
    if arguments.arch != "vgg16":  # vgg16's embedding passes a train-mode Dropout
        for size in arguments.channels_last_sizes:
            torch.save(train_mode_gradients(arguments, model, size), arguments.out_dir / f"gradient-{size}.pt")


def train_mode_gradients(arguments, model, size):
    trained = copy.deepcopy(model).train()  # train-mode passes update the running statistics
    images = normalised_images(arguments.seed + 1, BATCH, size)
    torch.manual_seed(arguments.seed + 3)
    projection = torch.randn(BATCH, embedding(arguments.arch, trained, images).shape[1])
    gradients = {"input": images, "projection": projection}
    for name, layout in (("input_grad", torch.contiguous_format), ("input_grad_channels_last", torch.channels_last)):
        net = trained.to(memory_format=layout)
        x = images.contiguous(memory_format=layout).detach().requires_grad_()
        (gradient,) = torch.autograd.grad((embedding(arguments.arch, net, x) * projection).sum(), x)
        gradients[name] = gradient.contiguous()
    return gradients


if __name__ == "__main__":
    main()
