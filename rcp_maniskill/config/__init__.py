"""Configuration: one typed dataclass per command, each field declared once (`fields.setting`) with
its default, its role and its help; `profiles/*.toml` override only what differs from the defaults.

    choices.py   every list of allowed values (tasks, profiles, methods, distractors, ...) and shared defaults
    fields.py    the field metadata: checks, key lists by role, CLI options
    profiles.py  reading a profile TOML
    model.py     ModelConfig (stored in every checkpoint)
    train.py     TrainConfig, the recipe keys, the upgrade of older checkpoints' configs
    collect.py   CollectConfig
    eval.py      EvalConfig
"""
