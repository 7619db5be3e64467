"""Held-out drives for Table I (HELD_OUT_SEEDS courses), with the settings of the
training dataset (window, label horizon 3 s, sweep stride 10 = 1 Hz), the drives of
`safenav.workflows.table1.held_out_drive_jobs`. Usage:

    python results/table1/build_held_out.py COURSES_PER_FAMILY MAX_STEPS STRIDE OUT.npz
"""

import json
import sys

from tqdm.auto import tqdm

from safenav.perception.dataset import save_cost_dataset
from safenav.perception.pillars import PillarConfig
from safenav.workflows.costmap_collection import run_drive_jobs, summarise, total_hours
from safenav.workflows.table1 import held_out_drive_jobs

per_family, steps, stride, out = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
config = PillarConfig(x_range_m=(-6.4, 32.0), y_range_m=(-16.0, 16.0))
jobs = held_out_drive_jobs(per_family, max_steps=steps)
results = run_drive_jobs(
    jobs,
    pillar_config=config,
    horizon_secs=3.0,
    sweep_stride=stride,
    progress=lambda r, n: tqdm(r, total=n, desc="held-out"),
)
samples = [s for r in results for s in r.samples]
save_cost_dataset(samples, out, pillar_config=config, horizon_secs=3.0)
print(json.dumps(summarise(results), indent=1), total_hours(results), len(samples))
