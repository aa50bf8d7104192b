"""`rcp train`: behaviour cloning of RcP / SSM / R3M agents, resumable, optionally with DDP.

- `loop`: `train`, the entry point: a recipe's runs in order, each run's epochs and steps;
- `workspace`: one run folder's state (resume, checkpoints, generators, where the run stands);
- `recipes`: what a recipe's runs are (RcP's stages, warm restarts), their initial weights and
  learning-rate schedule;
- `validation`: the metrics on the held-out episodes;
- `precision`: bf16 autocast, chosen once per run.

Each agent's batches come from its processor (`models/processors.py`).
"""
