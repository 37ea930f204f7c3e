#!/usr/bin/python3
"""The stage layering, checked: no source or header of a stage includes a header of a stage above it (the order of
ILE_STAGES in CMakeLists.txt), the cluster memory includes no other stage, and no product stage includes the lab.

  tests/layering.py ROOT      checks the checkout at ROOT; prints each violation as file:line and fails
  tests/layering.py --self-test  checks that a tree with each kind of violation is refused
"""
import os
import re
import sys
import tempfile

INCLUDE = re.compile(r'^\s*#\s*include\s*"([^"]+)"')


def stages_of(root):
    text = open(os.path.join(root, "CMakeLists.txt"), encoding="utf-8").read()
    match = re.search(r"set\(ILE_STAGES ([^)]*)\)", text)
    if not match:
        raise SystemExit("CMakeLists.txt: no set(ILE_STAGES ...) naming the stage order")
    return match.group(1).split()


def stage_of_path(relative, stages):
    """The stage a file of the checkout belongs to: src/<stage>/... or include/ile/<stage>/..."""
    parts = relative.split("/")
    if len(parts) >= 3 and parts[0] == "src" and parts[1] in stages:
        return parts[1]
    if len(parts) >= 4 and parts[0] == "include" and parts[1] == "ile" and parts[2] in stages:
        return parts[2]
    return None


def stage_of_include(name, own, stages):
    """The stage of an included header: "ile/<stage>/x.h", "<stage>/x.h" (src/, as the lab includes cli's), or
    a header beside the file (its own stage)."""
    parts = name.split("/")
    if len(parts) >= 3 and parts[0] == "ile" and parts[1] in stages:
        return parts[1]
    if len(parts) >= 2 and parts[0] in stages:
        return parts[0]
    return own


def violations(root):
    stages = stages_of(root)
    rank = {stage: i for i, stage in enumerate(stages)}
    found = []
    for top in ("src", "include"):
        for folder, _, files in os.walk(os.path.join(root, top)):
            for file in sorted(files):
                if not file.endswith((".h", ".hpp", ".cpp")):
                    continue
                path = os.path.join(folder, file)
                relative = os.path.relpath(path, root).replace(os.sep, "/")
                own = stage_of_path(relative, stages)
                if own is None:
                    continue
                for number, line in enumerate(open(path, encoding="utf-8"), 1):
                    match = INCLUDE.match(line)
                    if not match:
                        continue
                    included = stage_of_include(match.group(1), own, stages)
                    where = f"{relative}:{number}"
                    if included == "lab" and own != "lab":
                        found.append(f"{where}: the product stage {own} includes the lab's {match.group(1)}")
                    elif rank[included] > rank[own]:
                        found.append(f"{where}: stage {own} includes {match.group(1)} of {included}, a stage above it")
                    elif own == "memory" and included != "memory":
                        found.append(f"{where}: the cluster memory includes {match.group(1)} of {included}: it "
                                     "depends on Eigen only")
    return found


def self_test():
    cases = {
        "src/data/a.cpp": '#include "ile/io/results.h"\n',  # data below io
        "include/ile/memory/m.h": '#include "ile/data/stream.h"\n',  # memory depends on Eigen only
        "src/cli/c.cpp": '#include "ile/lab/commands.h"\n',  # the product includes the lab
        "src/lab/l.cpp": '#include "cli/options.h"\n#include "ile/data/stream.h"\n',  # allowed
        "src/io/i.cpp": '#include "hdf5_file.h"\n#include "ile/eval/metrics.h"\n',  # allowed
    }
    with tempfile.TemporaryDirectory(prefix="ile-layering") as root:
        with open(os.path.join(root, "CMakeLists.txt"), "w") as cmake:
            cmake.write("set(ILE_STAGES data memory eval io cli lab)\n")
        for relative, text in cases.items():
            os.makedirs(os.path.dirname(os.path.join(root, relative)), exist_ok=True)
            with open(os.path.join(root, relative), "w") as source:
                source.write(text)
        found = violations(root)
    expected = ["src/data/a.cpp:1", "include/ile/memory/m.h:1", "src/cli/c.cpp:1"]
    caught = [where for where in expected if any(v.startswith(where + ":") for v in found)]
    if caught != expected or len(found) != len(expected):
        print("the layering check missed or invented violations:", *found, sep="\n  ")
        return 1
    print(f"layering self-test: the {len(expected)} violations of a made-up tree are refused, nothing else")
    return 0


def main():
    if sys.argv[1:] == ["--self-test"]:
        return self_test()
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    found = violations(sys.argv[1])
    for violation in found:
        print(violation)
    if found:
        print(f"{len(found)} include(s) break the stage order of ILE_STAGES (CMakeLists.txt)")
        return 1
    print("layering: every include follows the stage order", " -> ".join(stages_of(sys.argv[1])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
