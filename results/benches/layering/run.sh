#!/bin/bash
# Issue 16's before/after: the benches of the current tree run against the package
# before the configs and layers change (67c2f83, the parent of its first commit) and
# after it (HEAD), alternately, twice, in one window on one machine, nothing else
# running. Each package is a folder holding `safenav/` with its release-built `_core`.
#
#   results/benches/layering/run.sh BEFORE_PKG AFTER_PKG OUT_DIR
set -euo pipefail
before=$1 after=$2 out=$3
benches=$(cd "$(dirname "$0")/../../../benches" && pwd)
python=${PYTHON:-python}
mkdir -p "$out"
uptime > "$out/load_before.txt"
for round in 1 2; do
    for version in before after; do
        pkg=$before; [ "$version" = after ] && pkg=$after
        for bench in bench_controller bench_sim bench_perception bench_penn; do
            echo "== $bench $version round $round"
            PYTHONPATH="$pkg:$benches" "$python" "$benches/$bench.py" \
                > "$out/${bench}_${version}_${round}.txt" 2>&1 || echo "   failed: see the file"
        done
    done
done
uptime > "$out/load_after.txt"
