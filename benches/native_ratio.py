"""Every criterion bench of the shipped build against the same bench built with
`-C target-cpu=native` (or `--target-cpu`) on this machine, run alternately in one
window.

    python benches/native_ratio.py                     # every bench, 3 rounds
    python benches/native_ratio.py --rounds 5 controller ensemble
    # An AVX2 machine's native build, on an AVX-512 one: both on the AVX2 path
    SAFENAV_SIMD=avx2 python benches/native_ratio.py --target-cpu x86-64-v3
    # This tree against another checkout (an earlier commit), both shipped builds
    python benches/native_ratio.py --before-tree ../before

The shipped build compiles for baseline x86-64 and picks its kernels at run time
(`SAFENAV_SIMD`); a native build lets the compiler use every extension of this CPU
everywhere. Both are built into their own target folders (`target/`,
`target/<target-cpu>/`), then each bench binary runs alternately, shipped then native,
`--rounds` times, each run in its own `CRITERION_HOME` so neither compares against
the other's history. A bench's figure is its best median over the rounds (these
hosts are noisy; the minimum is the least disturbed); the ratio is shipped / native
(above 1: the native build is faster). The target is every ratio <= 1.10.

`--before-tree PATH` compares against the benches of another checkout instead (built
from it into its own `target/`, the same flags): a change's before and after, run the
same way; the ratio is this tree / that one.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benches"))
from machine import cpu_name  # noqa: E402

BENCHES = ("controller", "ensemble", "pillars", "sim")


def build(
    target_dir: Path, rustflags: str | None, benches: list[str], tree: Path = ROOT
) -> dict[str, Path]:
    """Builds the bench binaries of the checkout `tree`; returns {bench name: executable}."""
    env = dict(os.environ, CARGO_TARGET_DIR=str(target_dir))
    if rustflags is not None:
        env["RUSTFLAGS"] = rustflags
    else:
        env.pop("RUSTFLAGS", None)
    cmd = ["cargo", "bench", "--no-run", "--message-format=json"]
    for name in benches:
        cmd += ["--bench", name]
    out = subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True, text=True)
    binaries: dict[str, Path] = {}
    for line in out.stdout.splitlines():
        message = json.loads(line)
        target = message.get("target", {})
        if (
            message.get("reason") == "compiler-artifact"
            and "bench" in target.get("kind", [])
            and message.get("executable")
        ):
            binaries[target["name"]] = Path(message["executable"])
    missing = sorted(set(benches) - set(binaries))
    if missing:
        raise SystemExit(f"cargo built no executable for {missing}")
    return binaries


def run(binary: Path, args: list[str]) -> dict[str, float]:
    """One run of a criterion binary; returns {bench id: median ns}."""
    with tempfile.TemporaryDirectory() as home:
        subprocess.run(
            [str(binary), "--bench", *args],
            cwd=ROOT,
            env=dict(os.environ, CRITERION_HOME=home),
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        medians: dict[str, float] = {}
        for estimates in Path(home).glob("**/new/estimates.json"):
            bench_id = str(estimates.parent.parent.relative_to(home))
            medians[bench_id] = json.loads(estimates.read_text())["median"]["point_estimate"]
        return medians


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("benches", nargs="*", help=f"some of {', '.join(BENCHES)} (default: all)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating runs per build")
    parser.add_argument(
        "--measurement-time", type=float, default=3.0, help="criterion seconds per bench"
    )
    parser.add_argument(
        "--target-cpu", default="native", help="the other build's -C target-cpu (default: native)"
    )
    parser.add_argument(
        "--before-tree",
        type=Path,
        default=None,
        help="compare against this checkout's shipped build instead of a native one",
    )
    args = parser.parse_args()
    benches = list(args.benches) or list(BENCHES)
    unknown = sorted(set(benches) - set(BENCHES))
    if unknown:
        parser.error(f"unknown benches {unknown}; expected some of {list(BENCHES)}")
    if args.before_tree is None:
        other = args.target_cpu
        against = f"-C target-cpu={other}"
        other_build = build(ROOT / "target" / other, against, benches)
    else:
        tree = args.before_tree.resolve()
        other, against = "before", f"the shipped build of {tree}"
        other_build = build(tree / "target", None, benches, tree)
    print(
        f"CPU: {cpu_name()}; SAFENAV_SIMD={os.environ.get('SAFENAV_SIMD', 'auto')}; "
        f"shipped build against {against}",
        flush=True,
    )
    builds = {"shipped": build(ROOT / "target", None, benches), other: other_build}
    criterion_args = ["--warm-up-time", "1", "--measurement-time", str(args.measurement_time)]
    best: dict[str, dict[str, float]] = {"shipped": {}, other: {}}
    for bench in benches:
        for _ in range(args.rounds):
            for name, binaries in builds.items():
                for bench_id, ns in run(binaries[bench], criterion_args).items():
                    best[name][bench_id] = min(ns, best[name].get(bench_id, float("inf")))
    print(f"{'bench':<44} {'shipped ms':>11} {other + ' ms':>10} {'ratio':>6}")
    worst = 0.0
    for bench_id in sorted(best["shipped"]):
        shipped, other_ns = best["shipped"][bench_id], best[other].get(bench_id)
        if other_ns is None:
            continue
        ratio = shipped / other_ns
        worst = max(worst, ratio)
        flag = "" if ratio <= 1.10 else "  > 1.10"
        print(f"{bench_id:<44} {shipped / 1e6:>11.3f} {other_ns / 1e6:>10.3f} {ratio:>6.2f}{flag}")
    print(f"worst ratio {worst:.2f} (target <= 1.10), best of {args.rounds} alternating rounds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
