#!/usr/bin/env bash
# Writes the README's key table from the key list itself (`ile run --help-keys markdown`), between
# `<!-- keys: ile run --help-keys markdown -->` and `<!-- /keys -->`. The test test-readme-keys fails while they differ.
#
#   scripts/readme_keys.sh [ILE_BINARY]       # default build/ile
set -euo pipefail
cd "$(dirname "$0")/.."
ile=${1:-build/ile}
table=$("$ile" run --help-keys markdown)
TABLE="$table" python3 - README.md <<'PY'
import os, re, sys
path = sys.argv[1]
text = open(path).read()
block = re.compile(r"(<!-- keys: ile run --help-keys markdown -->\n).*?(<!-- /keys -->)", re.S)
if not block.search(text):
    sys.exit(f"readme_keys.sh: {path} has no <!-- keys: ile run --help-keys markdown --> block")
open(path, "w").write(block.sub(lambda m: m.group(1) + os.environ["TABLE"] + "\n" + m.group(2), text))
print(f"readme_keys.sh: wrote the key table into {path}")
PY
