#!/usr/bin/env python3
"""Writes the README's figures from the JSON and Markdown that scripts/readme_figures.sh's runs left in a folder
(default runs/readme). Each figure sits between `<!-- figures: NAME -->` and `<!-- /figures -->` in README.md and
is replaced whole; a figure whose inputs are missing is an error, so the README never mixes runs of two sessions
without saying so.

    python3 scripts/readme_tables.py [--runs runs/readme] [--readme README.md]

Only the standard library: it runs on any python3.
"""
import argparse
import json
import re
import sys
from pathlib import Path


def load(path):
    try:
        with open(path) as file:
            return json.load(file)
    except FileNotFoundError:
        sys.exit(f"readme_tables.py: {path} is missing: run scripts/readme_figures.sh first")


def table_lines(markdown_file):
    """The Markdown table of a report (`ile ablate`'s ablation.md, `ile forgetting`'s forgetting.md)."""
    try:
        lines = Path(markdown_file).read_text().splitlines()
    except FileNotFoundError:
        sys.exit(f"readme_tables.py: {markdown_file} is missing: run scripts/readme_figures.sh first")
    return "\n".join(line for line in lines if line.startswith("|"))


def machine(runs):
    info = load(runs / "machine.json")
    runtime = load(runs / "default" / "results.json")["runtime"]
    return f"{info['date']}, {info['cpu']}, oneDNN ISA `{runtime['onednn_isa']}`, {runtime['threads']} threads"


def percent(value):
    return "–" if value is None else f"{100 * value:.2f} %"


def default_run(runs):
    results = load(runs / "default" / "results.json")
    rows = ["| step | labels seen | accuracy | clusters | stored MB | train s | test s |",
            "|---:|---:|---:|---:|---:|---:|---:|"]
    for step in results["steps"]:
        seconds = step["seconds"]
        train = seconds["describe"] + seconds["insert"] + seconds["update"] + seconds["reembed"]
        test = seconds["test_describe"] + seconds["test_predict"]
        rows.append(f"| {step['step']} | {step['seen_labels']} | {percent(step['accuracy'])} | {step['clusters']} | "
                    f"{step['stored_bytes'] / 1e6:.1f} | {train:.1f} | {test:.1f} |")
    final = results["final"]
    rows.append("")
    rows.append(f"Final accuracy **{percent(final['accuracy'])}**; average accuracy {percent(final['average_accuracy'])}, "
                f"forgetting {percent(final['forgetting'])}, BWT {percent(final['bwt'])}; {final['seconds']:.0f} s "
                f"({machine(runs)}).")
    return "\n".join(rows)


def report(name):
    return lambda runs: table_lines(runs / name / f"{name}.md") + f"\n\n({machine(runs)}.)"


def performance(runs):
    step = load(runs / "step.json")
    project = load(runs / "project.json")
    encoder = load(runs / "encoder.json")
    knn = load(runs / "knn.json")
    contention = load(runs / "contention.json")
    dist = load(runs / "dist.json")
    config = step["config"]
    ratios = step["ratios"]
    loads = contention["loads"]
    auto, fixed = "ile, threads auto", default_subject(loads)
    hours = project["total_seconds"] / 3600
    thesis_hours = project["thesis_gpu_seconds"] / 3600
    rows = [
        "| measure (same-run ratios) | figure | goal |",
        "|---|---:|---:|",
        f"| phase 2 speed, ile / PyTorch eager channels_last (`bench step`) | {ratios['phase2_speed']:.2f} | ≥ 1.2 |",
        f"| re-embedding speed, ile / TorchScript `optimize_for_inference` | {ratios['reembed_speed_vs_torchscript']:.2f} | ≥ 1.0 |",
        f"| phase 1 time / phase 2 time | {ratios['phase1_over_phase2']:.3f} | ≤ 0.1 |",
        f"| whole update time, ile / `scripts/reference_step.py` | {ratios['update_time']:.2f} | ≤ 0.7 |",
        f"| inference speed, ile best / PyTorch best (`bench encoder`) | {encoder['ratios']['inference']:.2f} | ≥ 1.0 |",
        f"| training step speed, ile / PyTorch eager channels_last | {encoder['ratios']['training']:.2f} | ≥ 1.0 |",
        f"| k-NN time / GEMM time, {knn['queries']} × {knn['centroids']} × {knn['dim']} (`bench knn`) | "
        f"{knn['knn_over_gemm']:.2f} | ≤ 1.5 |",
        f"| beside one busy thread, `--run.threads auto` / alone, describe / step (`bench contention`) | "
        f"{loads['busy-thread'][auto]['describe_ratio']:.2f} / {loads['busy-thread'][auto]['step_ratio']:.2f} | ≥ 0.4 |",
        f"| the same with the fixed default of 2 threads | {loads['busy-thread'][fixed]['describe_ratio']:.2f} / "
        f"{loads['busy-thread'][fixed]['step_ratio']:.2f} | |",
        f"| beside two busy threads, the default (2 threads) / alone, describe / step | "
        f"{loads['two-busy-threads'][fixed]['describe_ratio']:.2f} / {loads['two-busy-threads'][fixed]['step_ratio']:.2f} "
        f"| ≥ 0.3 / ≥ 0.4 |",
        f"| beside a 2-thread LibTorch job, the default / alone, step | {loads['libtorch-job'][fixed]['step_ratio']:.2f} "
        f"| ≥ 0.4 |",
        f"| beside a 2-thread LibTorch job, `auto` / alone | {loads['libtorch-job'][auto]['describe_ratio']:.2f} / "
        f"{loads['libtorch-job'][auto]['step_ratio']:.2f} | ≥ 0.3 |",
        f"| phase 2 on 2 ranks × 1 thread / 1 rank × 2 threads (`bench dist`) | "
        f"{dist['phase2']['two_ranks_per_rank_batchnorm'] / dist['phase2']['one_rank_two_threads']:.2f} | |",
        f"| time SyncBatchNorm (on by default) adds to phase 2 on 2 ranks | +{100 * dist['phase2']['sync_batchnorm_cost']:.0f} % | ≤ +20 % |",
        "",
        "| projected faithful CORe50 NICv2-79 `inc+d+r` run (`bench project-core50`) | hours | goal |",
        "|---|---:|---:|",
        f"| one machine of 2 cores | {hours:.2f} | ≤ {thesis_hours:.1f} (the thesis's GPU) |",
    ]
    for machines, goal in (("2", f"≤ {thesis_hours:.1f}"), ("4", "≤ 6"), ("8", "")):
        figure = dist["projection"][machines]["hours_10gbit_sync_batchnorm"]
        rows.append(f"| {machines} machines, 10 Gbit/s (measured link), SyncBatchNorm (`bench dist --projection`) | {figure:.2f} | {goal} |")
    rows.append("")
    rows.append(f"`bench step` ran MobileNetV2 at {config['size']} px on {config['views']} stored views, "
                f"{config['epochs_head']} head and {config['epochs_all']} all-layer epochs (eager inference); phase 2's share of the projection is "
                f"{100 * project['projected_seconds']['phase2'] / project['total_seconds']:.1f} % ({machine(runs)}).")
    return "\n".join(rows)


def default_subject(loads):
    """The name of `bench contention`'s subject that runs ile's defaults ("ile, 2 threads (default: ...)")."""
    return next(name for name in loads["alone"] if name.startswith("ile, 2 threads (default"))


def shared_cpu(runs):
    contention = load(runs / "contention.json")
    loads = contention["loads"]
    others = [load_name for load_name in loads if load_name != "alone"]
    rows = ["| subject | alone: describe / step img/s | " + " | ".join(f"{name}: ratios" for name in others) + " |",
            "|---|---:|" + "---:|" * len(others)]
    for subject, alone in loads["alone"].items():
        ratios = " | ".join(f"{loads[name][subject]['describe_ratio']:.2f} / {loads[name][subject]['step_ratio']:.2f}"
                            for name in others)
        rows.append(f"| {subject} | {alone['describe']:.0f} / {alone['step']:.0f} | {ratios} |")
    rows.append("")
    rows.append(f"`bench contention`: {contention['arch']} at {contention['size']} px, describe {contention['views']} "
                f"views per call, SGD steps of {contention['train_batch']}; a ratio is the rate under the load over "
                f"the same subject's rate alone, describe / step ({machine(runs)}).")
    rows.append("")
    rows.append("| recognizer threads | load | threads at the end | p50 ms | p99 ms | p99 / p99 alone |")
    rows.append("|---|---|---:|---:|---:|---:|")
    for name in ("classify.json", "classify-fixed.json"):
        figures = load(runs / name)
        for load_name, latency in figures["loads"].items():
            rows.append(f"| {figures['threads']} | {load_name} | {latency['threads_at_end']} | {latency['p50_ms']:.2f} | "
                        f"{latency['p99_ms']:.2f} | {latency['p99_ratio_to_alone']:.2f} |")
    classify = load(runs / "classify.json")
    rows.append("")
    rows.append(f"`bench classify` on the main job's bundle ({classify['labels']} labels), one 128 px image per call, "
                f"{classify['calls']} timed calls per load after 1.5 s of untimed ones.")
    return "\n".join(rows)


def ros_node(runs):
    ros = load(runs / "ros.json")
    rows = [f"| ~threads | p50 ms | p99 ms | Recognizer::classify p99 ms | p99 / classify p99 | "
            f"classify p99 at {ros['rate']:.0f} Hz ms | p99 / it | frames | recognised | dropped | node CPU (cores) | "
            "longest gap s |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    settings = list(ros["threads"].items())
    if "retraining" in ros:
        settings.append(("auto, during a ~retrain", ros["retraining"]))
    for setting, f in settings:
        rows.append(f"| {setting} | {f['p50_ms']:.2f} | {f['p99_ms']:.2f} | {f['classify_p99_ms']:.2f} | "
                    f"{f['p99_ratio_to_classify']:.2f} | {f['classify_at_rate_p99_ms']:.2f} | "
                    f"{f['p99_ratio_to_classify_at_rate']:.2f} | {f['frames']} | {f['recognised']} | {f['dropped']} | "
                    f"{f['node_cores']:.2f} | {f['longest_gap_seconds']:.3f} |")
    rows.append("")
    text = (f"`bench ros` on the main job's bundle (exported `--with-views`): {ros['width']}x{ros['height']} bgr8 "
            f"frames at {ros['rate']:.0f} Hz for {ros['seconds']:.0f} s per setting, after 2 s of warm-up")
    if "retraining" in ros:
        r = ros["retraining"]
        text += (f"; the retrain row for the whole retrain, {r['retrain_seconds']:.1f} s "
                 f"(\"{r['retrain_message']}\")")
    rows.append(text + f" ({machine(runs)}).")
    return "\n".join(rows)


def data_parallel(runs):
    dist = load(runs / "dist.json")
    phase2 = dist["phase2"]
    one = phase2["one_rank_two_threads"]
    rows = ["| phase 2 layout | img/s | ratio to 1 rank × 2 threads |", "|---|---:|---:|",
            f"| 1 rank × 2 threads | {one:.1f} | 1.00 |"]
    for name, key in (("2 ranks × 1 thread, SyncBatchNorm (the default)", "two_ranks_sync_batchnorm"),
                      ("2 ranks × 1 thread, per-rank BatchNorm", "two_ranks_per_rank_batchnorm")):
        rows.append(f"| {name} | {phase2[key]:.1f} | {phase2[key] / one:.2f} |")
    rows += ["", "| gradient all-reduce (2 ranks × 1 thread, SyncBatchNorm) | img/s | exposed communication, ms per step |",
             "|---|---:|---:|",
             f"| started during backward, bucket by bucket (the default) | {phase2['two_ranks_sync_batchnorm']:.1f} | "
             f"{1e3 * phase2['exposed_gradient_seconds']:.1f} |",
             f"| started after backward | {phase2['two_ranks_gradients_after_backward']:.1f} | "
             f"{1e3 * phase2['exposed_gradient_seconds_after_backward']:.1f} |"]
    step = phase2["step_seconds_per_rank_batchnorm"]
    compute = phase2["sync_batchnorm_compute_seconds"]
    each = phase2["sync_batchnorm_us_per_allreduce"]
    reductions = 2 * phase2["batch_norm_layers"] * each * 1e-6
    rest = phase2["sync_batchnorm_step_seconds"] - compute - reductions
    rows += ["", f"SyncBatchNorm adds {100 * phase2['sync_batchnorm_cost']:.1f} % to phase 2 on 2 ranks "
             f"({1e3 * phase2['sync_batchnorm_step_seconds']:.1f} ms to a step of {1e3 * step:.1f} ms):", "",
             "| part of SyncBatchNorm's cost | ms per step | % of the step without it |", "|---|---:|---:|",
             f"| its compute on one rank, against BatchNorm2d (no communication) | {1e3 * compute:.1f} | "
             f"{100 * compute / step:.1f} |",
             f"| its {2 * phase2['batch_norm_layers']} small all-reduces, {each:.0f} µs each inside phase 2 (latency and "
             f"the wait for the other rank) | {1e3 * reductions:.1f} | {100 * reductions / step:.1f} |",
             f"| the rest: below zero when the small all-reduces waited for a rank that per-rank BatchNorm waits for "
             f"at the gradient all-reduce instead | {1e3 * rest:.1f} | {100 * rest / step:.1f} |",
             "", "| BatchNorm channels C | all-reduce of 2C floats alone, µs |", "|---:|---:|"]
    rows += [f"| {channels} | {us:.0f} |"
             for channels, us in sorted(dist["small_allreduce_us"].items(), key=lambda item: int(item[0]))]
    links = dist["links"]
    rows += ["", "| link (2 namespaces, 1 rank × 1 thread each) | gradient all-reduce ms, measured | model | "
             "small all-reduce µs (C = 32), measured | model | phase-2 step ms, measured | model |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for rate, link in sorted(links.items(), key=lambda item: float(item[0].rstrip("gbit"))):
        rows.append(f"| {rate} | {1e3 * link['gradient_seconds']:.1f} | {1e3 * link['model_gradient_seconds']:.1f} | "
                    f"{1e6 * link['small_seconds']['32']:.0f} | {1e6 * link['model_small_seconds']:.0f} | "
                    f"{1e3 * link['step_seconds']:.1f} | {1e3 * link['model_step_seconds']:.1f} |")
    used = dist["projection"].pop("links")
    rows += ["", "The projection's links, measured above: " + "; ".join(
        f"{rate} {1e6 * link['latency_seconds']:.0f} µs per message and {8 * link['bytes_per_second'] / 1e9:.2f} Gbit/s"
        for rate, link in used.items() if link["measured"]) + "."]
    rows += ["", "| machines | 1 Gbit/s h | 10 Gbit/s h | 1 Gbit/s h, SyncBatchNorm | 10 Gbit/s h, SyncBatchNorm |",
             "|---:|---:|---:|---:|---:|"]
    for machines, hours in dist["projection"].items():
        rows.append(f"| {machines} | {hours['hours_1gbit']:.2f} | {hours['hours_10gbit']:.2f} | "
                    f"{hours['hours_1gbit_sync_batchnorm']:.2f} | {hours['hours_10gbit_sync_batchnorm']:.2f} |")
    rows.append("")
    rows.append(f"`bench dist --hosts netns`: {dist['arch']} at {dist['size']} px, {dist['views']} views, SGD steps of "
                f"{dist['train_batch']}, ranks on 127.0.0.1 and across the shaped links; the projection of the faithful "
                f"NICv2-79 `inc+d+r` run uses the links' measured latency and bandwidth ({machine(runs)}).")
    return "\n".join(rows)


FIGURES = {
    "default-run": default_run,
    "ablation": report("ablation"),
    "forgetting": report("forgetting"),
    "performance": performance,
    "shared-cpu": shared_cpu,
    "data-parallel": data_parallel,
    "ros-node": ros_node,
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("runs/readme"))
    parser.add_argument("--readme", type=Path, default=Path("README.md"))
    args = parser.parse_args()
    text = args.readme.read_text()
    block = re.compile(r"(<!-- figures: ([a-z-]+) -->\n).*?(<!-- /figures -->)", re.S)
    found = set()

    def replace(match):
        name = match.group(2)
        if name not in FIGURES:
            sys.exit(f"readme_tables.py: {args.readme} names an unknown figure '{name}'")
        found.add(name)
        return match.group(1) + FIGURES[name](args.runs) + "\n" + match.group(3)

    text = block.sub(replace, text)
    if found != set(FIGURES):
        sys.exit(f"readme_tables.py: {args.readme} lacks the figures {sorted(set(FIGURES) - found)}")
    args.readme.write_text(text)
    print(f"readme_tables.py: wrote {len(found)} figures into {args.readme}")


if __name__ == "__main__":
    main()
