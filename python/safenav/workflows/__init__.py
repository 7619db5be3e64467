"""Workflows: what drives the models and the simulator end to end. Data collection
(`dynamics_collection` for the PENN, `costmap_collection` for the cost network), the
training pipeline of the shipped weights (`pretrain`), meta-training
(`meta_training`), and the paper's experiments (`dynamics_experiments`; Table I in
`table1`; Table II and Q3 in `table2`, `q3`, `encounters`, over the navigator's runs
in `navigation_runs`). Nothing below this layer imports it; `safenav.reproduce` and
`safenav.cli` sit above it."""
