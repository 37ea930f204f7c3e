"""Converts torchvision classification weights into an ILE weight file.

Usage (with Debian's python, which has torch and torchvision; scripts/setup.sh installs them):

  /usr/bin/python3 scripts/convert_torchvision.py --arch mobilenet_v2 --state-dict mobilenet_v2.pth \\
      --out mobilenet_v2.pt
  /usr/bin/python3 scripts/convert_torchvision.py --arch resnet50 --weights IMAGENET1K_V2 --out resnet50.pt
  /usr/bin/python3 scripts/convert_torchvision.py --arch vgg16 --random-seed 0 --num-classes 10 --out vgg16.pt

--state-dict takes a torchvision state dict saved with torch.save, plain or inside a checkpoint dict under
"state_dict" or "model", with or without the "module." prefix of DataParallel. --weights downloads a
torchvision weights enum (IMAGENET1K_V1, DEFAULT, ...) and needs internet. --random-seed builds the
torchvision network with its random initialisation after torch.manual_seed(N).

The output is a torch.save zip archive of the plain dict
  {"format": "ile-weights", "version": 2, "arch": ARCH, "tensors": {torchvision name: tensor}, "sha256": HEX}
with contiguous float32 tensors (num_batches_tracked stays int64), which LibTorch's torch::pickle_load reads;
it cannot read the OrderedDict of a torchvision state dict. `ile weights inspect FILE` shows what a file
holds. "sha256" covers the tensors in name order, each as its name, a NUL, its shape as comma-separated
sizes, a NUL and its little-endian bytes (tensors_sha256 below); ILE refuses a file whose tensors differ.
"""

import argparse
import hashlib
import os
import sys
import tempfile
from pathlib import Path

import torch
import torchvision

WEIGHTS_FORMAT = "ile-weights"
WEIGHTS_VERSION = 2  # 2: "sha256" of the tensors
ARCHS = ("mobilenet_v2", "resnet50", "vgg16")
# The last Linear, whose rows are the classes: the only tensor whose shape may differ from torchvision's.
HEAD_WEIGHT = {"mobilenet_v2": "classifier.1.weight", "resnet50": "fc.weight", "vgg16": "classifier.6.weight"}


class ConversionError(Exception):
    """A state dict that cannot become an ILE weight file; the message says why."""


def build_model(arch, seed=None, num_classes=1000):
    """The torchvision network, randomly initialised after torch.manual_seed(seed) if a seed is given."""
    if seed is not None:
        torch.manual_seed(seed)
    return getattr(torchvision.models, arch)(weights=None, num_classes=num_classes)


def read_state_dict(path):
    """A state dict from a .pth file: plain, or a checkpoint holding it under "state_dict" or "model"."""
    try:
        loaded = torch.load(path, map_location="cpu")
    except Exception as error:  # torch.load raises whatever unpickling a foreign file raises
        raise ConversionError(f"{path}: cannot be read with torch.load: {error}") from error
    for key in ("state_dict", "model"):
        if isinstance(loaded, dict) and isinstance(loaded.get(key), dict):
            loaded = loaded[key]
            break
    if not isinstance(loaded, dict):
        raise ConversionError(f"{path}: holds a {type(loaded).__name__}, not a state dict")
    # DataParallel and DistributedDataParallel save their wrapped module under "module.".
    return {name[len("module."):] if name.startswith("module.") else name: tensor
            for name, tensor in loaded.items()}


def download_state_dict(arch, weights_name):
    """The state dict of a torchvision weights enum such as IMAGENET1K_V1 or DEFAULT, downloaded if needed."""
    weights_enum = torchvision.models.get_model_weights(arch)
    if weights_name not in weights_enum.__members__:
        raise ConversionError(f"{arch} has no weights {weights_name}; choose one of "
                              f"{', '.join(weights_enum.__members__)}")
    weights = weights_enum[weights_name]
    try:
        return weights.get_state_dict(progress=True)
    except OSError as error:  # urllib's URLError is an OSError
        raise ConversionError(
            f"downloading {weights.url} failed ({error}): --weights needs internet; download the file "
            f"elsewhere and pass it with --state-dict") from error


def validate_state_dict(arch, state_dict, source):
    """Checks names and shapes against a fresh torchvision network whose head has the state dict's rows.

    Returns the number of classes. Raises ConversionError naming the first mismatch.
    """
    head = HEAD_WEIGHT[arch]
    if head not in state_dict:
        raise ConversionError(f"{source}: missing tensor {head}, the head of torchvision {arch}")
    num_classes = state_dict[head].shape[0]
    expected = build_model(arch, num_classes=num_classes).state_dict()
    for name, tensor in expected.items():
        if name not in state_dict:
            raise ConversionError(f"{source}: missing tensor {name}, which torchvision {arch} has")
        if state_dict[name].shape != tensor.shape:
            raise ConversionError(f"{source}: tensor {name} has shape {list(state_dict[name].shape)}, "
                                  f"torchvision {arch} expects {list(tensor.shape)}")
    for name in state_dict:
        if name not in expected:
            raise ConversionError(f"{source}: unexpected tensor {name}, "
                                  f"which torchvision {arch} does not have")
    return num_classes


def tensors_sha256(tensors):
    """The weight file's checksum; src/encoders/weights.cpp computes the same."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        tensor = tensors[name]
        digest.update(name.encode() + b"\0" + ",".join(str(d) for d in tensor.shape).encode() + b"\0")
        digest.update(tensor.contiguous().numpy().tobytes())
    return digest.hexdigest()


def write_weights(arch, state_dict, out):
    """Writes an ILE weight file atomically: readers never see a half-written file under `out`."""
    tensors = {name: tensor.detach().contiguous() if name.endswith("num_batches_tracked")
               else tensor.detach().to(torch.float32).contiguous()
               for name, tensor in state_dict.items()}
    contents = {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "arch": arch, "tensors": tensors,
                "sha256": tensors_sha256(tensors)}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    try:
        # mkstemp creates the file private; give it the permissions a plain open would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        with os.fdopen(descriptor, "wb") as stream:
            torch.save(contents, stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, out)
    except BaseException:
        os.unlink(temporary)
        raise


def parse_arguments():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arch", required=True, choices=ARCHS)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--state-dict", type=Path, metavar="FILE.pth",
                        help="torchvision state dict to convert")
    source.add_argument("--weights", metavar="ENUM",
                        help="torchvision weights to download, e.g. IMAGENET1K_V1")
    source.add_argument("--random-seed", type=int, metavar="N", help="torchvision's random initialisation")
    parser.add_argument("--num-classes", type=int, metavar="N",
                        help="head size: built with --random-seed (default 1000), checked otherwise")
    parser.add_argument("--out", required=True, type=Path, help="ILE weight file to write")
    arguments = parser.parse_args()
    if arguments.num_classes is not None and arguments.num_classes <= 0:
        parser.error("--num-classes must be positive")
    return arguments


def main():
    arguments = parse_arguments()
    try:
        if arguments.random_seed is not None:
            num_classes = 1000 if arguments.num_classes is None else arguments.num_classes
            state_dict = build_model(arguments.arch, arguments.random_seed, num_classes).state_dict()
        else:
            if arguments.state_dict is not None:
                source = str(arguments.state_dict)
                state_dict = read_state_dict(arguments.state_dict)
            else:
                source = f"{arguments.arch} {arguments.weights}"
                state_dict = download_state_dict(arguments.arch, arguments.weights)
            num_classes = validate_state_dict(arguments.arch, state_dict, source)
            if arguments.num_classes is not None and arguments.num_classes != num_classes:
                raise ConversionError(f"{source}: the head has {num_classes} classes, --num-classes says "
                                      f"{arguments.num_classes}")
        write_weights(arguments.arch, state_dict, arguments.out)
    except ConversionError as error:
        sys.exit(f"convert_torchvision: {error}")
    print(f"wrote {arguments.out}: {arguments.arch}, {len(state_dict)} tensors, {num_classes} classes")


if __name__ == "__main__":
    main()
