#!/usr/bin/python3
"""Soak: a synthetic CORe50 NICv2-391 inc+d run end to end, with a checkpoint after every batch.

After every batch (when `ile run` logs its checkpoint) it samples the process's resident memory (VmRSS),
its open file descriptors and the checkpoint's size, then prints the series, checks the targets and plots
them:
  - RSS from batch 100 to the last within +-10 % of its mean over those batches;
  - the same number of open descriptors after every batch (those of image and checkpoint files that happen to
    be open at the sample are not counted);
  - checkpoint size bounded by the cap: every step holds at most S clusters per label seen (results.json), and
    from batch 100 on the checkpoint grows by at most 2 KB per batch beyond the memory's stored bytes (the
    per-step record that every checkpoint carries).
Exits 1 if a target is missed. The images are SYNTHETIC (`ile data synth-core50`), not CORe50.

  scripts/soak.py [--out runs/soak] [--frames 10] [--size 32] [--descriptor mobilenet_v2] [--cap 20]
"""
import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def parse_arguments():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ile", default=str(REPO / "build" / "ile"))
    parser.add_argument("--out", default=str(REPO / "runs" / "soak"), help="folder for the data, the run and the report")
    parser.add_argument("--batches", type=int, default=391)
    parser.add_argument("--frames", type=int, default=10, help="frames per object and session")
    parser.add_argument("--size", type=int, default=32, help="image side")
    parser.add_argument("--descriptor", default="mobilenet_v2", help="at input size --size for CNNs")
    parser.add_argument("--test-subsample", type=int, default=10, help="score every n-th test view per step")
    parser.add_argument("--cap", type=int, default=20, help="memory.cap (clusters per label)")
    parser.add_argument("--threads", type=int, default=2)
    return parser.parse_args()


def sample(pid, transient_folders):
    with open(f"/proc/{pid}/status") as status:
        rss_kb = next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))
    descriptors = 0
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:  # closed since the listing
            continue
        descriptors += not any(target.startswith(folder) for folder in transient_folders)
    return rss_kb / 1024.0, descriptors


def main():
    a = parse_arguments()
    out = Path(a.out).resolve()  # descriptors are compared by absolute path
    data = out / "data"
    out.mkdir(parents=True, exist_ok=True)
    subprocess.run([a.ile, "data", "synth-core50", "--out", str(data), "--objects", "50", "--sessions", "11",
                    "--frames", str(a.frames), "--size", str(a.size), "--batches", str(a.batches)], check=True)
    command = [a.ile, "run", "--data.source", "core50", "--data.root", str(data),
               "--data.filelists", str(data / "batches_filelists"), "--data.scenario", f"nicv2_{a.batches}",
               "--descriptor.kind", a.descriptor, "--descriptor.size", str(a.size), "--encoder.input_size",
               str(max(32, a.size)), "--data.test_subsample", str(a.test_subsample),
               "--learner.variant", "inc+d", "--memory.cap", str(a.cap),
               "--checkpoint.every", "1", "--run.threads", str(a.threads), "--output.dir", str(out / "run"),
               "--overwrite"]
    print("soak:", " ".join(command), flush=True)
    start = time.monotonic()
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    checkpoint_line = re.compile(r"checkpoint (\S+step-(\d+)\.h5) \(")
    series = []  # (batch, rss MB, open descriptors, checkpoint MB)
    for line in process.stdout:
        match = checkpoint_line.search(line)
        if match is None:
            if "error" in line or "warn" in line:
                print(line, end="")
            continue
        rss, descriptors = sample(process.pid, (str(data), str(out / "run" / "checkpoints")))
        series.append((int(match.group(2)), rss, descriptors, os.path.getsize(match.group(1)) / 1e6))
        if len(series) % 50 == 0:
            print(f"batch {series[-1][0]}: RSS {rss:.1f} MB, {descriptors} descriptors, "
                  f"checkpoint {series[-1][3]:.2f} MB", flush=True)
    if process.wait() != 0:
        sys.exit(f"soak: ile run failed with status {process.returncode}")
    seconds = time.monotonic() - start

    print("\n| batch | RSS MB | open fds | checkpoint MB |\n|---:|---:|---:|---:|")
    for batch, rss, descriptors, checkpoint in series:
        if batch in (1, 2, 5, 10, 25, 50) or batch % 50 == 0 or batch == series[-1][0]:
            print(f"| {batch} | {rss:.1f} | {descriptors} | {checkpoint:.3f} |")
    with open(out / "run" / "results.json") as results:
        steps = {step["step"]: step for step in json.load(results)["steps"]}
    late = [s for s in series if s[0] >= 100]
    rss_mean = statistics.mean(s[1] for s in late)
    rss_spread = max(abs(s[1] - rss_mean) / rss_mean for s in late)
    descriptor_counts = sorted({s[2] for s in series})
    over_cap = [b for b, step in steps.items() if step["clusters"] > a.cap * step["seen_labels"]]
    overhead = {s[0]: s[3] * 1e6 - steps[s[0]]["stored_bytes"] for s in series}  # bytes beyond the memory's
    growth = (overhead[late[-1][0]] - overhead[late[0][0]]) / max(1, late[-1][0] - late[0][0])
    targets = [
        (f"RSS from batch 100 on within +-10 % of its mean {rss_mean:.1f} MB", rss_spread <= 0.10,
         f"largest deviation {100 * rss_spread:.1f} %"),
        ("open descriptors constant", len(descriptor_counts) == 1, f"seen {descriptor_counts}"),
        ("at most S clusters per label seen at every step", not over_cap, f"over at steps {over_cap[:5]}"),
        ("checkpoint beyond the stored memory grows <= 2 KB per batch from batch 100", growth <= 2048,
         f"{growth:.0f} bytes per batch; memory {steps[late[-1][0]]['stored_bytes'] / 1e6:.2f} MB, "
         f"checkpoint {late[-1][3]:.2f} MB at the end"),
    ]
    print(f"\n{len(series)} batches in {seconds:.0f} s ({a.descriptor}, {a.size} px, {a.frames} frames, S = {a.cap})")
    for name, held, detail in targets:
        print(f"{'held' if held else 'MISSED'}: {name} ({detail})")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figure, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    batches = [s[0] for s in series]
    for axis, column, label in zip(axes, (1, 2, 3), ("RSS (MB)", "open descriptors", "checkpoint (MB)")):
        axis.plot(batches, [s[column] for s in series])
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0].axvspan(100, batches[-1], alpha=0.1, label="RSS target window")
    axes[0].legend(loc="lower right")
    axes[-1].set_xlabel("batch")
    figure.suptitle(f"soak: synthetic NICv2-{a.batches} inc+d, checkpoint every batch")
    figure.tight_layout()
    figure.savefig(out / "soak.png", dpi=100)
    print(f"wrote {out / 'soak.png'}")
    sys.exit(0 if all(held for _, held, _ in targets) else 1)


if __name__ == "__main__":
    main()
