"""`safenav demo` on the navigator, and `safenav experiment table2`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from safenav import pretrained
from safenav.cli.common import typed_command
from safenav.cli.meta import add_table1_command
from safenav.control import Controller, ControllerConfig
from safenav.errors import ConfigError
from safenav.executor import make_executor
from safenav.vehicle import WHEELBASE_M

__all__ = ["add_experiment_commands", "navigator_demo"]


def _controller_config(args: argparse.Namespace) -> ControllerConfig:
    """The demo's MPPI settings: the navigator's (`NavigatorConfig`), or for the
    PRIVILEGED ground-truth drive `DRIVE_CONTROLLER` with `--horizon-steps`. The core
    checks them here, on a kinematic controller, so a refused setting (e.g. buffers
    over its limit) fails before seconds of loading weights or building terrain."""
    from safenav.dynamics import KinematicBicycle
    from safenav.navigation import NavigatorConfig
    from safenav.navigation.ground_truth import DRIVE_CONTROLLER

    if args.method == "ground_truth":
        config = DRIVE_CONTROLLER.replace(horizon_steps=args.horizon_steps)
    else:
        config = NavigatorConfig().controller
    config = config.replace(seed=args.seed, num_threads=args.num_threads)
    if args.num_samples is not None:
        config = config.replace(num_samples=args.num_samples)
    Controller(KinematicBicycle(), config=config)
    return config


def navigator_demo(args: argparse.Namespace) -> int:
    """Drives a simulator scenario with `Navigator.pretrained(args.method)` from its
    LiDAR alone, or for `ground_truth` with the PRIVILEGED `GroundTruthCostmap` and
    the kinematic bicycle (`navigation.ground_truth`); prints the outcome and writes
    a figure."""
    from safenav.navigation import Navigator, NavigatorConfig
    from safenav.navigation.episode import motion_summary, plot_navigation, run_episode
    from safenav.sim.env import OffroadEnv, SimConfig

    out = Path(args.out)
    if out.is_dir():
        raise ConfigError(f"--out: {out} is a directory; expected a PNG file path")
    config = _controller_config(args)
    print(f"scenario        {args.scenario} in the rapier3d simulator (seed {args.seed})")
    if args.method == "ground_truth":
        from safenav.dynamics import KinematicBicycle
        from safenav.navigation.ground_truth import drive_on_ground_truth
        from safenav.perception.ground_truth import GroundTruthCostmap

        log, navigator = drive_on_ground_truth(
            args.scenario,
            KinematicBicycle(wheelbase_m=WHEELBASE_M),
            controller=config,
            seed=args.seed,
            max_steps=args.max_steps,
        )
        assert isinstance(navigator.perception, GroundTruthCostmap)
        costmap, map_name = navigator.perception.costmap, "PRIVILEGED ground-truth map"
        print(
            "method          ground_truth: PRIVILEGED GroundTruthCostmap (the terrain's true "
            "heights, not the LiDAR): a reference, not the paper's method"
        )
        model = "the kinematic bicycle"
    else:
        from safenav.dynamics import EnsembleDynamics

        navigator = Navigator.pretrained(args.method, config=NavigatorConfig(controller=config))
        env = OffroadEnv(args.scenario, config=SimConfig(lidar_columns=args.lidar_columns))
        log = run_episode(env, navigator, seed=args.seed, max_steps=args.max_steps)
        costmap, map_name = navigator.costmap, "final local map"
        print(
            f"method          {args.method}: {type(navigator.perception).__name__} from the "
            "LiDAR alone, no prior map"
        )
        print(f"weights         {_weights_used(args.method, pretrained.manifest())}")
        dynamics = navigator.controller.dynamics
        assert isinstance(dynamics, EnsembleDynamics)
        model = f"the PENN ({dynamics.num_members} members)"
    steps = len(log.commands)
    total = log.timings_ms["total"]
    print(
        f"controller      MPPI on {model}, "
        f"{config.num_samples} samples x {config.horizon_steps} steps, "
        f"{navigator.controller.num_threads} threads"
    )
    print(
        f"outcome         {log.outcome} after {steps} steps ({steps * config.dt_secs:.1f} s), "
        f"wall {log.wall_secs:.1f} s"
    )
    speeds = np.hypot(log.states[1:, 3], log.states[1:, 4]) if steps else np.zeros(1)
    print(f"mean speed      {speeds.mean():.2f} m/s (target {config.weights.target_speed_mps} m/s)")
    for name, (mean, peak) in motion_summary(log.truth).items():
        print(f"{name:22s} mean {mean:7.3f}  max {peak:8.3f}")
    if steps:
        parts = ", ".join(
            f"{k} {np.median(v):.1f}" for k, v in log.timings_ms.items() if k != "total"
        )
        print(
            f"cycle time      p50 {np.percentile(total, 50):.1f} ms, "
            f"p95 {np.percentile(total, 95):.1f} ms ({parts} ms median)"
        )
    figure = plot_navigation(log, costmap, out, map_name=map_name)
    print(f"figure          {figure}")
    return 0 if log.reached_goal else 1


def _weights_used(method: str, manifest: dict[str, Any]) -> str:
    """The shipped files a method loads, each with its SHA-256 prefix and data hours."""
    files = manifest.get("files", {})
    hours = {
        "costmodel": manifest.get("costmodel", {}).get("dataset", {}).get("driving_hours"),
        "penn": manifest.get("penn", {}).get("driving_hours"),
        "costmodel_meta": manifest.get("costmodel_meta", {})
        .get("dataset", {})
        .get("driving_hours"),
    }
    parts = []
    loads = {"ours": ("costmodel", "penn"), "ours_adapt": ("costmodel_meta", "penn")}
    for name in loads.get(method, ("penn",)):
        entry = files.get(name, {})
        data = f", {hours[name]} h of driving" if hours.get(name) is not None else ""
        parts.append(f"{entry.get('file', name)} (sha256 {entry.get('sha256', '?')[:12]}{data})")
    return "safenav.pretrained: " + " + ".join(parts)


def _table2(args: argparse.Namespace) -> int:
    from safenav.workflows.navigation_runs import run_progress
    from safenav.workflows.table2 import plot_table2, run_table2, write_table2

    out = Path(args.out)
    with run_progress(args.runs * len(args.methods), quiet=args.quiet) as on_run:
        rows, logs = run_table2(
            methods=args.methods,
            runs=args.runs,
            seed=args.seed,
            scenario=args.scenario,
            lidar_columns=args.lidar_columns,
            num_threads=args.num_threads,
            max_steps=args.max_steps,
            workers=args.workers,
            runs_dir=None if args.fresh else out / "runs",
            controller=_controller_overrides(args),
            on_run=on_run,
        )
    command = typed_command(args)
    paths = write_table2(rows, logs, out, command=command)
    paths.append(plot_table2(logs, out / "table2_trajectories.png"))
    print(paths[2].read_text())
    for path in paths:
        print(f"wrote {path}")
    return 0


def _controller_overrides(args: argparse.Namespace) -> tuple[tuple[str, Any], ...]:
    """`RunSettings.controller` from the flags (none: the navigator's defaults)."""
    return () if args.track_lethal is None else (("track_lethal", args.track_lethal),)


def _q3(args: argparse.Namespace) -> int:
    from safenav.workflows.navigation_runs import RunSettings, RunStore, drive_runs, run_progress
    from safenav.workflows.q3 import plot_q3, write_q3

    out = Path(args.out)
    executor = make_executor(args.executor, workers=args.workers, address=args.address)
    settings = RunSettings(
        scenario="q3",
        lidar_columns=args.lidar_columns,
        num_threads=args.num_threads,
        max_steps=args.max_steps,
        controller=_controller_overrides(args),
        adaptation=(("start_after_impacts", args.adapt_after_impacts),),
    )
    try:
        with run_progress(args.runs * len(args.methods), quiet=args.quiet) as on_run:
            logs = drive_runs(
                settings,
                methods=args.methods,
                runs=args.runs,
                seed=args.seed,
                executor=executor,
                store=None if args.fresh else RunStore(out / "runs"),
                on_run=on_run,
            )
    finally:
        close = getattr(executor, "close", None)
        if close is not None:
            close()
    command = typed_command(args)
    paths = write_q3(logs, out, command=command) + plot_q3(logs, out)
    print(paths[2].read_text())
    for path in paths:
        print(f"wrote {path}")
    return 0


def add_demo_arguments(demo: argparse.ArgumentParser) -> None:
    demo.add_argument(
        "--method",
        default="ours",
        choices=["ours", "ours_adapt", "elevation", "slope", "ground_truth"],
        help=(
            "costmap source: ours (the learned cost network and anomaly model), ours_adapt "
            "(the meta-trained network adapted online from the IMU), the "
            "elevation or slope baseline, all from the LiDAR; ground_truth is PRIVILEGED "
            "(the terrain's true heights, kinematic model; a reference, not a result) "
            "(default: %(default)s)"
        ),
    )
    demo.add_argument(
        "--lidar-columns", type=int, default=1024, help="the shipped cost model is trained on 1024"
    )


def add_experiment_commands(commands: Any) -> None:
    """`safenav experiment table2`, `q3` and `table1`."""
    experiment = commands.add_parser("experiment", help="the paper's experiments")
    sub = experiment.add_subparsers(dest="experiment", required=True)
    table2 = sub.add_parser(
        "table2", help="Table II: navigation on Q2 with each method's costmaps, paired seeds"
    )
    table2.add_argument("--runs", type=int, default=15)
    table2.add_argument(
        "--methods",
        nargs="+",
        default=["elevation", "slope", "ours"],
        choices=["ours", "ours_adapt", "elevation", "slope"],
    )
    table2.add_argument("--out", default="table2", help="folder (default: %(default)s)")
    table2.add_argument("--seed", type=int, default=0, help="first seed (default: %(default)s)")
    table2.add_argument("--scenario", default="q2")
    table2.add_argument("--lidar-columns", type=int, default=1024)
    table2.add_argument("--num-threads", type=int, default=None, help="MPPI threads per run")
    table2.add_argument(
        "--workers", type=int, default=1, help="processes driving runs in parallel (same results)"
    )
    table2.add_argument(
        "--max-steps", type=int, default=None, help="cut every run short (smoke tests)"
    )
    table2.add_argument(
        "--fresh",
        action="store_true",
        help="drive every run again (default: reuse the runs in OUT/runs made by the "
        "same settings and weights)",
    )
    table2.add_argument(
        "--track-lethal",
        type=float,
        default=None,
        help="a track level no rollout may touch (default: none, NAVIGATION_WEIGHTS)",
    )
    table2.add_argument("--quiet", action="store_true", help="no progress bar")
    table2.set_defaults(run=_table2)

    q3 = sub.add_parser(
        "q3",
        help="Q3: impacts at each obstacle on laps 2-3 against lap 1, with and without adaptation",
    )
    q3.add_argument("--runs", type=int, default=15)
    q3.add_argument(
        "--methods",
        nargs="+",
        default=["ours", "ours_adapt"],
        choices=["ours", "ours_adapt", "elevation", "slope"],
    )
    q3.add_argument("--out", default="q3", help="folder (default: %(default)s)")
    q3.add_argument("--seed", type=int, default=0, help="first seed (default: %(default)s)")
    q3.add_argument("--lidar-columns", type=int, default=1024)
    q3.add_argument("--num-threads", type=int, default=None, help="MPPI threads per run")
    q3.add_argument("--workers", type=int, default=1, help="local processes (same results)")
    q3.add_argument("--executor", choices=["local", "ray"], default="local")
    q3.add_argument("--address", default=None, help="Ray cluster address")
    q3.add_argument("--max-steps", type=int, default=None, help="cut every run short")
    q3.add_argument("--fresh", action="store_true", help="drive every run again")
    q3.add_argument(
        "--track-lethal",
        type=float,
        default=None,
        help="a track level no rollout may touch (default: none, NAVIGATION_WEIGHTS)",
    )
    q3.add_argument(
        "--adapt-after-impacts",
        type=int,
        default=3,
        help="ours_adapt starts adapting once its IMU has felt this many impacts "
        "(0: from the start; default: %(default)s, as the paper's vehicle)",
    )
    q3.add_argument("--quiet", action="store_true", help="no progress bar")
    q3.set_defaults(run=_q3)

    # Table I (`safenav.cli.meta`): registered here, defined there.
    add_table1_command(sub)
