#!/usr/bin/python3
"""The PyTorch side of `ile bench step --compare`: the same incremental inc+d+r update in PyTorch eager with
torchvision, written the way a careful Python user would write it.

Usage: /usr/bin/python3 scripts/reference_step.py --spec DIR/spec.json --threads 2
`ile bench step` writes spec.json (and the stored views, the new batch and the test views) and runs this script
with the same threads and allocator settings (MALLOC_* in the environment). It does the same work with the
same counts:

  fill (not timed): describe the stored views, insert them into a memory (S per label, merge-closest)
  describe  decode the new batch's PNGs, embed them (eval, inference_mode, channels_last)
  insert    insert them into the memory; a label beyond S merges its closest pair (higher score kept)
  update    head resized to the labels; stored views to one input tensor once (preprocess); phase 1 on
            features computed once by the frozen backbone (phase1_features) then head epochs on them
            (phase1_head, dropout as torchvision places it); phase 2: all layers, train mode, channels_last
  reembed   every stored view embedded again; centroids replaced
  test      decode + embed the test views, k-NN (k = 5, mode, ties to the nearest)

and, after phase 2, TorchScript `optimize_for_inference` for re-embedding and the test (its script + freeze
time reported apart). Prints one JSON object: {"stages": {stage: seconds}, "torchscript": {...}, ...}.
Progress goes to stderr.
"""
import argparse
import json
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from torchvision.io import decode_png, read_file

MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
START = time.perf_counter()


def log(message):
    print(f"[reference_step {time.perf_counter() - START:7.1f} s] {message}", file=sys.stderr, flush=True)


def to_input(rgb_uint8_nchw, size, channels_last):
    """uint8 N x 3 x H x W RGB -> ImageNet-normalised float input, resized to size x size."""
    x = rgb_uint8_nchw.float().div_(255)
    if x.shape[-1] != size or x.shape[-2] != size:
        x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False,
                          antialias=size < x.shape[-1])
    x = x.sub_(MEAN).div_(STD)
    return x.contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format)


class MobileNetEmbed(torch.nn.Module):
    """torchvision network up to its last global pooling (thesis Ch. 8's embedding), not normalised."""

    def __init__(self, model):
        super().__init__()
        self.features = model.features

    def forward(self, x):
        return torch.flatten(F.adaptive_avg_pool2d(self.features(x), 1), 1)


class ResNetEmbed(torch.nn.Module):
    def __init__(self, model):
        super().__init__()
        self.body = torch.nn.Sequential(model.conv1, model.bn1, model.relu, model.maxpool, model.layer1,
                                        model.layer2, model.layer3, model.layer4, model.avgpool)

    def forward(self, x):
        return torch.flatten(self.body(x), 1)


class VggEmbed(torch.nn.Module):  # fc7 after ReLU
    def __init__(self, model):
        super().__init__()
        self.features, self.avgpool, self.fc = model.features, model.avgpool, model.classifier[:-1]

    def forward(self, x):
        return self.fc(torch.flatten(self.avgpool(self.features(x)), 1))


def Embed(model, arch):
    return {"mobilenet_v2": MobileNetEmbed, "resnet50": ResNetEmbed, "vgg16": VggEmbed}[arch](model)


def head_of(model, arch):
    return model.fc if arch == "resnet50" else model.classifier[-1]


def set_head(model, arch, num_classes):
    old = head_of(model, arch)
    if old.out_features == num_classes:
        return
    new = torch.nn.Linear(old.in_features, num_classes)
    keep = min(old.out_features, num_classes)
    with torch.no_grad():
        new.weight[:keep] = old.weight[:keep]
        new.bias[:keep] = old.bias[:keep]
    if arch == "resnet50":
        model.fc = new
    else:
        model.classifier[-1] = new


def head_dropout(arch):
    return 0.2 if arch == "mobilenet_v2" else 0.0  # vgg16's dropouts sit before fc7, resnet50 has none


def embed_all(embed, inputs, batch):
    """L2-normalised embeddings of a preprocessed input tensor, batch by batch."""
    parts = []
    with torch.inference_mode():
        for first in range(0, inputs.shape[0], batch):
            parts.append(F.normalize(embed(inputs[first:first + batch]), dim=1))
    return torch.cat(parts)


def decode_and_embed(embed, paths, size, batch, channels_last):
    """Decodes PNGs (RGB, as torchvision reads them) and embeds them, one encoder batch at a time."""
    parts = []
    with torch.inference_mode():
        for first in range(0, len(paths), batch):
            images = torch.stack([decode_png(read_file(p)) for p in paths[first:first + batch]])
            parts.append(F.normalize(embed(to_input(images, size, channels_last)), dim=1))
    return torch.cat(parts)


def epoch_batches(generator, count, batch):
    order = torch.randperm(count, generator=generator)
    batches = [order[s:s + batch] for s in range(0, count, batch)]
    if len(batches) > 1 and batches[-1].numel() == 1:
        batches[-2] = torch.cat([batches[-2], batches.pop()])
    return batches


class Memory:
    """Per label at most S clusters; a label beyond S merges its closest pair (the higher score is kept, +1)."""

    def __init__(self, cap, k):
        self.cap, self.k = cap, k
        self.labels = {}  # label -> dict(centroids=list of tensors, scores, orders, views)
        self.order = 0

    def insert(self, descriptor, label, view):
        entry = self.labels.setdefault(label, {"centroids": [], "scores": [], "orders": [], "views": []})
        entry["centroids"].append(descriptor)
        entry["scores"].append(0)
        entry["orders"].append(self.order)
        entry["views"].append(view)
        self.order += 1
        if self.cap and len(entry["centroids"]) > self.cap:
            c = torch.stack(entry["centroids"])
            d = torch.cdist(c, c)
            d.fill_diagonal_(float("inf"))
            d = torch.triu(d) + torch.tril(torch.full_like(d, float("inf")))
            i, j = divmod(int(torch.argmin(d)), d.shape[1])
            keep, drop = (i, j) if entry["scores"][i] >= entry["scores"][j] else (j, i)
            entry["scores"][keep] += 1
            for key in ("centroids", "scores", "orders", "views"):
                del entry[key][drop]

    def clusters(self):
        """(label, view) of every cluster, in insertion order."""
        items = [(o, label, v) for label, e in self.labels.items() for o, v in zip(e["orders"], e["views"])]
        return [(label, v) for _, label, v in sorted(items)]

    def set_centroids(self, by_view):
        for e in self.labels.values():
            e["centroids"] = [by_view[v] for v in e["views"]]

    def predict(self, queries):
        rows = [(o, label, c) for label, e in self.labels.items() for o, c in zip(e["orders"], e["centroids"])]
        rows.sort(key=lambda r: r[0])
        centroids = torch.stack([r[2] for r in rows])
        labels = torch.tensor([r[1] for r in rows])
        distances = (queries * queries).sum(1, keepdim=True) - 2 * queries @ centroids.T + \
            (centroids * centroids).sum(1)[None, :]
        nearest = torch.topk(distances, min(self.k, len(rows)), dim=1, largest=False).indices
        top = labels[nearest]
        counts = F.one_hot(top, int(labels.max()) + 1).sum(1)
        votes = counts.gather(1, top)
        first = (votes == votes.max(1, keepdim=True).values).int().argmax(1)
        return top.gather(1, first[:, None]).squeeze(1)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--spec", required=True)
    parser.add_argument("--threads", type=int, required=True)
    parser.add_argument("--channels-last", type=int, default=1)
    args = parser.parse_args()
    spec = json.load(open(args.spec))

    torch.set_num_threads(args.threads)
    # ile flushes denormals to zero unless ILE_DENORMALS=keep; the comparison uses the same setting.
    torch.set_flush_denormal(os.environ.get("ILE_DENORMALS") != "keep")
    torch.manual_seed(spec["seed"])
    arch, size, channels_last = spec["arch"], spec["size"], bool(args.channels_last)
    layout = torch.channels_last if channels_last else torch.contiguous_format
    encoder_batch, train_batch = spec["encoder_batch"], spec["train_batch"]
    model = getattr(torchvision.models, arch)().to(memory_format=layout).eval()
    embed = Embed(model, arch)

    side = spec["image_size"]
    stored_labels = spec["stored_labels"]
    stored = np.fromfile(spec["stored_file"], dtype=np.uint8).reshape(len(stored_labels), side, side, 3)
    # The memory keeps the views as they arrived (uint8, BGR as ile's OpenCV holds them): RGB N x 3 x H x W.
    views = [torch.from_numpy(stored[i][:, :, ::-1].copy()).permute(2, 0, 1) for i in range(len(stored_labels))]
    view_labels = list(stored_labels)
    memory = Memory(spec["cap"], spec["k"])

    # fill (set-up, not timed)
    filled = embed_all(embed, to_input(torch.stack(views), size, channels_last), encoder_batch) if views else None
    for i, label in enumerate(stored_labels):
        memory.insert(filled[i], label, i)
    log(f"memory filled with {len(views)} views; timing one update")
    stages = {}

    # describe the new batch: decode + embed
    t = time.perf_counter()
    batch_paths = [b["path"] for b in spec["batch"]]
    batch_images = [decode_png(read_file(p)) for p in batch_paths]
    parts = []
    with torch.inference_mode():
        for first in range(0, len(batch_images), encoder_batch):
            x = to_input(torch.stack(batch_images[first:first + encoder_batch]), size, channels_last)
            parts.append(F.normalize(embed(x), dim=1))
    described = torch.cat(parts)
    stages["describe"] = time.perf_counter() - t

    t = time.perf_counter()
    for i, b in enumerate(spec["batch"]):
        views.append(batch_images[i])
        view_labels.append(b["label"])
        memory.insert(described[i], b["label"], len(views) - 1)
    stages["insert"] = time.perf_counter() - t

    # update: the views the memory keeps, in cluster order
    t_update = time.perf_counter()
    clusters = memory.clusters()
    t = time.perf_counter()
    inputs = to_input(torch.stack([views[v] for _, v in clusters]), size, channels_last)
    targets = torch.tensor([label for label, _ in clusters])
    stages["preprocess"] = time.perf_counter() - t
    set_head(model, arch, int(targets.max()) + 1)
    head = head_of(model, arch)
    generator = torch.Generator().manual_seed(spec["seed"])

    t = time.perf_counter()
    model.eval()
    with torch.no_grad():
        features = torch.cat([embed(inputs[f:f + train_batch]) for f in range(0, inputs.shape[0], train_batch)])
    stages["phase1_features"] = time.perf_counter() - t
    t = time.perf_counter()
    head.train()
    optimizer = torch.optim.SGD(head.parameters(), lr=spec["head_lr"], momentum=spec["momentum"])
    for _ in range(spec["epochs_head"]):
        for batch in epoch_batches(generator, inputs.shape[0], train_batch):
            optimizer.zero_grad()
            x = F.dropout(features.index_select(0, batch), head_dropout(arch), True)
            F.cross_entropy(head(x), targets.index_select(0, batch)).backward()
            optimizer.step()
    stages["phase1_head"] = time.perf_counter() - t

    t = time.perf_counter()
    model.train()
    optimizer = torch.optim.SGD(model.parameters(), lr=spec["all_lr"], momentum=spec["momentum"])
    for epoch in range(spec["epochs_all"]):
        for batch in epoch_batches(generator, inputs.shape[0], train_batch):
            x = inputs.index_select(0, batch).contiguous(memory_format=layout)
            optimizer.zero_grad()
            F.cross_entropy(model(x), targets.index_select(0, batch)).backward()
            optimizer.step()
        if spec["epochs_all"] > 1:
            log(f"phase 2 epoch {epoch + 1}/{spec['epochs_all']}")
    model.eval()
    stages["phase2"] = time.perf_counter() - t
    stages["update_other"] = max(0.0, time.perf_counter() - t_update - sum(
        stages[k] for k in ("preprocess", "phase1_features", "phase1_head", "phase2")))

    # re-embed, eager
    t = time.perf_counter()
    reembedded = embed_all(embed, inputs, encoder_batch)
    memory.set_centroids({v: reembedded[i] for i, (_, v) in enumerate(clusters)})
    stages["reembed"] = time.perf_counter() - t

    # evaluation, eager
    test_paths = [s["path"] for s in spec["test"]]
    test_labels = torch.tensor([s["label"] for s in spec["test"]])
    t = time.perf_counter()
    test_descriptors = decode_and_embed(embed, test_paths, size, encoder_batch, channels_last)
    stages["test_describe"] = time.perf_counter() - t
    t = time.perf_counter()
    predicted = memory.predict(test_descriptors)
    stages["test_predict"] = time.perf_counter() - t
    accuracy = float((predicted == test_labels).float().mean())

    # TorchScript optimize_for_inference for the same inference stages (freeze is needed after every update)
    torchscript = {}
    t = time.perf_counter()
    model_contiguous = Embed(model, arch).eval()
    with torch.no_grad():
        model.to(memory_format=torch.contiguous_format)
        scripted = torch.jit.optimize_for_inference(torch.jit.script(model_contiguous))
    torchscript["freeze"] = time.perf_counter() - t
    contiguous_inputs = inputs.contiguous()
    t = time.perf_counter()
    embed_all(scripted, contiguous_inputs, encoder_batch)
    torchscript["reembed"] = time.perf_counter() - t
    t = time.perf_counter()
    decode_and_embed(scripted, test_paths, size, encoder_batch, False)
    torchscript["test_describe"] = time.perf_counter() - t
    log("done: " + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()))

    print(json.dumps({"stages": stages, "torchscript": torchscript, "accuracy": accuracy,
                      "stored_views": int(inputs.shape[0]), "threads": torch.get_num_threads(),
                      "torch": torch.__version__, "torchvision": torchvision.__version__,
                      "flush_denormal": os.environ.get("ILE_DENORMALS") != "keep"}))


if __name__ == "__main__":
    main()
