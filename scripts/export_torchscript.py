#!/usr/bin/python3
"""Turns an encoder's tensors, as `ile export` hands them over, into a frozen TorchScript embedder.

Run by `ile export` with Debian's /usr/bin/python3 (python3-torch, python3-torchvision). The input is
torch::pickle_save of {"arch": str, "gap512": bool, "normalize": bool, "tensors": {name: tensor}} with
torchvision's parameter names; the output module maps an ImageNet-normalised N x 3 x H x W batch to the
embedding ILE describes with: the global-average-pooled features (MobileNetV2, ResNet50, VGG16 gap512) or
VGG16's fc7 after ReLU, L2-normalised if asked. Frozen in eval mode without numerics rewrites, so that its
outputs equal LibTorch's eager ones.
"""

import argparse

import torch
import torch.nn.functional as F
import torchvision


class PooledFeatures(torch.nn.Module):
    """MobileNetV2, and VGG16 with gap512: global average pool of `features`."""

    def __init__(self, model, normalize: bool):
        super().__init__()
        self.features = model.features
        self.normalize = normalize

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.adaptive_avg_pool2d(self.features(x), 1).flatten(1)
        return F.normalize(x, dim=1) if self.normalize else x


class ResNetPooled(torch.nn.Module):
    def __init__(self, model, normalize: bool):
        super().__init__()
        self.conv1, self.bn1 = model.conv1, model.bn1
        self.layer1, self.layer2, self.layer3, self.layer4 = model.layer1, model.layer2, model.layer3, model.layer4
        self.normalize = normalize

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.max_pool2d(torch.relu(self.bn1(self.conv1(x))), 3, 2, 1)
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        x = F.adaptive_avg_pool2d(x, 1).flatten(1)
        return F.normalize(x, dim=1) if self.normalize else x


class VggFc7(torch.nn.Module):
    def __init__(self, model, normalize: bool):
        super().__init__()
        self.features = model.features
        self.fc7 = model.classifier[:5]  # fc6, ReLU, dropout (off in eval), fc7, ReLU
        self.normalize = normalize

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.fc7(F.adaptive_avg_pool2d(self.features(x), 7).flatten(1))
        return F.normalize(x, dim=1) if self.normalize else x


def embedder(model, arch, gap512, normalize):
    if arch == "resnet50":
        return ResNetPooled(model, normalize)
    if arch == "vgg16" and not gap512:
        return VggFc7(model, normalize)
    return PooledFeatures(model, normalize)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tensors", required=True, help="file written by ile export (torch::pickle_save)")
    parser.add_argument("--out", required=True, help="TorchScript file to write")
    args = parser.parse_args()
    contents = torch.load(args.tensors)
    arch, tensors = contents["arch"], contents["tensors"]
    head = {"mobilenet_v2": "classifier.1.weight", "resnet50": "fc.weight", "vgg16": "classifier.6.weight"}[arch]
    model = getattr(torchvision.models, arch)(weights=None, num_classes=tensors[head].shape[0])
    model.load_state_dict(tensors, strict=True)
    module = embedder(model, arch, bool(contents["gap512"]), bool(contents["normalize"])).eval()
    frozen = torch.jit.freeze(torch.jit.script(module), optimize_numerics=False)
    frozen.save(args.out)


if __name__ == "__main__":
    main()
