#!/usr/bin/env python3
"""Writes the generated seed inputs of tests/fuzz/corpus/: the IDX pairs (fuzz-idx's input is a 2-byte big-endian
length of the images file, the images file, then the labels file) and the bundle manifests (fuzz-bundle writes
memory.h5 and labels.json with fixed contents next to the manifest, so these seeds can name them with their true
size and SHA-256). The valid checkpoint and image-pack seeds come from the ile binary instead (see README.md); this
script seals the damaged ones that are not sealed yet (see seal_hdf5_seeds).

Run from anywhere: python3 tests/fuzz/make_seeds.py
"""
import copy
import gzip
import hashlib
import json
import struct
from pathlib import Path

CORPUS = Path(__file__).resolve().parent / "corpus"

# The fixed files of fuzz-bundle.cpp; keep both in step.
FIXED_FILES = {"memory.h5": b"ile fuzz memory\n", "labels.json": b'{"labels": ["mug", "cup"]}\n'}


def idx_images(images, count=None, rows=28, cols=28, magic=0x00000803):
    header = struct.pack(">IIII", magic, len(images) if count is None else count, rows, cols)
    return header + b"".join(images)


def idx_labels(labels, count=None, magic=0x00000801):
    return struct.pack(">II", magic, len(labels) if count is None else count) + bytes(labels)


def idx_input(images_file, labels_file):
    assert len(images_file) < 1 << 16
    return struct.pack(">H", len(images_file)) + images_file + labels_file


def gz(data):
    return gzip.compress(data, compresslevel=9, mtime=0)


def write_idx_seeds():
    folder = CORPUS / "idx"
    folder.mkdir(parents=True, exist_ok=True)
    image_a = bytes((r * 28 + c) % 256 for r in range(28) for c in range(28))
    image_b = bytes(255 - b for b in image_a)
    seeds = {
        "valid-plain": idx_input(idx_images([image_a, image_b]), idx_labels([3, 9])),
        "valid-gzip": idx_input(gz(idx_images([image_a, image_b])), gz(idx_labels([3, 9]))),
        "valid-gzip-images-plain-labels": idx_input(gz(idx_images([image_a])), idx_labels([0])),
        "empty-sets": idx_input(idx_images([]), idx_labels([])),
        "truncated-images": idx_input(idx_images([image_a], count=2), idx_labels([1, 2])),
        "truncated-gzip": idx_input(gz(idx_images([image_a, image_b]))[:-9], gz(idx_labels([3, 9]))),
        "count-mismatch": idx_input(idx_images([image_a]), idx_labels([1, 2])),
        "label-out-of-range": idx_input(idx_images([image_a]), idx_labels([10])),
        "wrong-size": idx_input(idx_images([image_a[:27 * 27]], rows=27, cols=27), idx_labels([1])),
        "swapped-magic": idx_input(idx_labels([1]), idx_images([image_a])),
        "trailing-data": idx_input(idx_images([image_a]) + b"\0", idx_labels([1]) + b"\0"),
        "huge-count": idx_input(idx_images([image_a], count=0xFFFFFFFF), idx_labels([1], count=0xFFFFFFFF)),
    }
    for name, data in seeds.items():
        (folder / name).write_bytes(data)


def entry(name, content=None):
    data = FIXED_FILES[name] if content is None else content
    return {"name": name, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def write_bundle_seeds():
    folder = CORPUS / "bundle"
    folder.mkdir(parents=True, exist_ok=True)
    # The manifest `ile export` wrote for a raw-descriptor inc run (corpus/bundle/exported.json, whose files are
    # not there), with the file entries of fuzz-bundle's fixed files.
    valid = json.loads((folder / "exported.json").read_text())
    valid["files"] = {"memory": entry("memory.h5"), "labels": entry("labels.json")}
    cnn = copy.deepcopy(valid)
    cnn["descriptor"] = {"kind": "mobilenet_v2", "size": 0, "encoder": {
        "arch": "mobilenet_v2", "input_size": 128, "normalize": True, "gap512": False, "channels_last": True,
        "optimize_inference": False,
        "mean_rgb": [0.485, 0.456, 0.406], "std_rgb": [0.229, 0.224, 0.225],
        "input": "N x 3 x input_size x input_size float, RGB scaled to [0, 1], minus mean_rgb, over std_rgb"}}
    cnn["files"]["encoder"] = {"name": "encoder.h5", "bytes": 1234, "sha256": "0" * 64}
    bow = copy.deepcopy(valid)
    bow["descriptor"] = {"kind": "bow_orb", "size": 64}
    bow["files"]["vocabulary"] = {"name": "vocabulary.yml", "bytes": 10, "sha256": "a" * 64}
    taught = copy.deepcopy(valid)
    taught["generation"] = 3
    taught["variant"] = "inc+d"
    taught["memory"].update({"metric": "cosine", "policy": "combination", "cap": 20, "unknown_distance": 0.75,
                             "seed": 18446744073709551615})
    bad_sha = copy.deepcopy(valid)
    bad_sha["files"]["labels"]["sha256"] = hashlib.sha256(b"other").hexdigest()
    bad_size = copy.deepcopy(valid)
    bad_size["files"]["memory"]["bytes"] = 17
    path_escape = copy.deepcopy(valid)
    path_escape["files"]["memory"]["name"] = "../memory.h5"
    self_named = copy.deepcopy(valid)
    self_named["files"]["extra"] = {"name": "manifest.json", "bytes": 0, "sha256": "f" * 64}
    old_version = dict(valid, version=1)
    static_with_encoder = copy.deepcopy(valid)
    static_with_encoder["descriptor"]["encoder"] = cnn["descriptor"]["encoder"]
    seeds = {
        "valid.json": json.dumps(valid, indent=2) + "\n",
        "valid-cnn.json": json.dumps(cnn, indent=2) + "\n",
        "valid-bow-orb.json": json.dumps(bow) + "\n",
        "taught.json": json.dumps(taught, indent=2) + "\n",
        "bad-sha.json": json.dumps(bad_sha) + "\n",
        "bad-size.json": json.dumps(bad_size) + "\n",
        "path-escape.json": json.dumps(path_escape) + "\n",
        "self-named.json": json.dumps(self_named) + "\n",
        "old-version.json": json.dumps(old_version) + "\n",
        "static-with-encoder.json": json.dumps(static_with_encoder) + "\n",
        "not-json.json": '{"format": "ile-bundle", "version": 5,\n',
    }
    for name, text in seeds.items():
        (folder / name).write_text(text)


SEAL_TAG = b"ile-sealed-hdf5 1\n"
SEAL_BYTES = 512


def seal(hdf5_bytes):
    """The file with ILE's seal (src/data/hdf5.cpp) in front. HDF5 finds a superblock at offset 512 too and then
    takes 512 as its base address, so an HDF5 file written without a user block reads the same behind it."""
    header = SEAL_TAG + b"sha256 " + hashlib.sha256(hdf5_bytes).hexdigest().encode() + b"\nbytes %d\n" % len(hdf5_bytes)
    return header.ljust(SEAL_BYTES, b"\0") + hdf5_bytes


def seal_hdf5_seeds():
    """Seals the damaged HDF5 seeds, which were found before files had seals, so that the fuzzers start from inputs
    that reach the code behind the seal. The `unsealed-` seeds stay as they are: they must be refused at the seal."""
    for target in ("checkpoint", "image-pack"):
        for seed in sorted((CORPUS / target).glob("*.h5")):
            data = seed.read_bytes()
            if not data.startswith(SEAL_TAG) and not seed.name.startswith("unsealed-"):
                seed.write_bytes(seal(data))


if __name__ == "__main__":
    write_idx_seeds()
    write_bundle_seeds()
    seal_hdf5_seeds()
