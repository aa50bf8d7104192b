"""One source of truth for configuration: fields declared once, profiles that override only what
differs, key lists derived from the field roles, one upgrade of older checkpoints' configs, and the
CLI options and docs/cli.md generated from the declarations."""

import dataclasses
import json
import re
from pathlib import Path

import pytest
import typer
from conftest import one_line_error, rcp

from rcp_maniskill.cli.main import app
from rcp_maniskill.config.choices import METHODS, PROFILES
from rcp_maniskill.config.collect import CollectConfig
from rcp_maniskill.config.eval import EvalConfig
from rcp_maniskill.config.model import ModelConfig, upgrade_model_config
from rcp_maniskill.config.profiles import load_profile
from rcp_maniskill.config.train import TrainConfig, fixed_keys, recipe_keys, upgrade_train_config

ROOT = Path(__file__).resolve().parents[1]
#: The configs every profile resolved to before the config package: the shipped weights were
#: trained with these, so a change here makes them stale.
RESOLVED = json.loads((ROOT / "tests" / "data" / "resolved_profiles.json").read_text())
#: Fields added since, each with the old behaviour as its default (what a stored config without
#: them meant): RcP's levers against the paper's losses' shortcuts.
ADDED = dict(rcp_norm="batch", paste_backgrounds="collection", ipa_fp32=False)
#: ... and the training's variant (none: the method itself, `config/variants.py`).
ADDED_TRAIN = dict(ADDED, variant=None)


@pytest.mark.parametrize("profile", PROFILES)
def test_every_profile_resolves_to_the_configs_the_shipped_weights_were_trained_with(profile):
    for method in METHODS:
        cfg = TrainConfig.from_profile(profile, method=method)
        assert cfg.to_dict() == {**RESOLVED[f"train/{profile}/{method}"], **ADDED_TRAIN}, method
        assert upgrade_train_config(RESOLVED[f"train/{profile}/{method}"]) == cfg.to_dict(), method
        assert dataclasses.asdict(cfg.model_config(7)) == {**RESOLVED[f"model/{profile}/{method}"], **ADDED}, method
    assert CollectConfig.from_profile(profile).to_dict() == RESOLVED[f"collect/{profile}"]
    assert dataclasses.asdict(EvalConfig.from_profile(profile)) == RESOLVED[f"eval/{profile}"]


def test_the_recipe_and_resume_keys_are_the_lists_they_replace():
    """The recipe keys decide whether shipped weights are current: they must not move."""
    old_recipe = ("profile", "epochs", "batch_size", "lr", "lr_schedule", "weight_decay", "image_size", "stop_at",
                  "output_stride", "width", "queue_size", "cross_negatives", "ipa_mask_weight", "ipa_target",
                  "warmup_epochs", "init", "val_fraction", "max_shift", "max_steps_per_epoch", "encoder_epochs",
                  "rcp_stage", "policy_init") + tuple(ADDED)
    assert set(recipe_keys()) == set(old_recipe) and len(recipe_keys()) == len(old_recipe)
    arch = ("image_size", "stop_at", "output_stride", "width", "queue_size", "method", "variant", "task")
    rcp_only = ("cross_negatives", "ipa_mask_weight", "ipa_target", "rcp_stage", "policy_init") + tuple(ADDED)
    assert set(fixed_keys("ssm")) == set(arch)
    assert set(fixed_keys("rcp")) == set(arch + rcp_only)


@pytest.mark.parametrize("section,cls", [("collect", CollectConfig), ("train", TrainConfig), ("eval", EvalConfig)])
def test_a_profile_sets_only_known_fields_and_only_where_they_differ_from_the_default(section, cls):
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for profile in PROFILES:
        table = load_profile(profile).get(section, {})
        flat = {k: v for k, v in table.items() if not isinstance(v, dict)}
        for key, value in flat.items():
            assert key in defaults, f"{profile}.toml [{section}] {key}: not a field of {cls.__name__}"
            assert value != defaults[key], f"{profile}.toml [{section}] {key} = {value!r} is the default"
        for method, per in ((k, v) for k, v in table.items() if isinstance(v, dict)):
            assert method in METHODS, f"{profile}.toml [{section}.{method}]"
            for key, value in per.items():
                assert key in defaults and value != {**defaults, **flat}[key], f"{profile}.toml [{section}.{method}] {key}"


def test_an_older_config_gets_what_a_missing_key_meant_then():
    rcp = {k: v for k, v in TrainConfig(method="rcp", cross_negatives=True).to_dict().items()
           if k not in ("rcp_stage", "ipa_target")}
    up = upgrade_train_config(rcp)
    assert up["rcp_stage"] == "joint" and up["ipa_target"] == "arm" and up["cross_negatives"] is True
    ssm = {k: v for k, v in TrainConfig(method="ssm").to_dict().items() if k != "rcp_stage"}
    assert upgrade_train_config(ssm)["rcp_stage"] == "all"
    model = {k: v for k, v in dataclasses.asdict(ModelConfig(width=32)).items()
             if k not in ("stop_at", "output_stride", "queue_size", "stage")}
    assert upgrade_model_config({**model, "gone": 1}) == {**dataclasses.asdict(ModelConfig(width=32)), "stop_at": "layer4",
                                                          "output_stride": 32, "queue_size": 4096}


@pytest.mark.parametrize("cls,kw,message", [
    (TrainConfig, dict(method="cnn"), "--method 'cnn' is not one of rcp, ssm, r3m"),
    (TrainConfig, dict(lr_schedule="step"), "--lr-schedule 'step' is not one of constant, cosine"),
    (TrainConfig, dict(epochs=0), "--epochs 0 must be at least 1"),
    (TrainConfig, dict(lr=float("nan")), "--lr nan must be a non-negative number"),
    (TrainConfig, dict(restarts=-1), "--restarts -1 must be >= 0"),
    (TrainConfig, dict(partial_checkpoint_s=-1.0), "partial_checkpoint_s -1.0 must be a non-negative number"),
    (TrainConfig, dict(output_stride=32), "--output-stride 32 is not one of 8, 16 (stop_at layer3)"),
    (ModelConfig, dict(stage="both"), "stage 'both' is not one of joint, encoder, policy"),
    (CollectConfig, dict(num_traj=0), "--num-traj 0 must be at least 1"),
    (EvalConfig, dict(episodes=0), "--episodes 0 must be at least 1"),
])
def test_a_config_checks_its_fields_when_made(cls, kw, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        cls(**kw)


def _options(command: str) -> dict:
    group = typer.main.get_command(app)
    return {p.name: p for p in group.commands[command].params if p.param_type_name == "option"}


def test_train_and_collect_offer_every_declared_field_under_its_old_flag_with_its_help_and_choices():
    old_train = {"--task", "--method", "--data", "--out", "--seed", "--profile", "--epochs", "--batch-size", "--lr",
                 "--lr-schedule", "--warmup-epochs", "--output-stride", "--cross-negatives", "--paper-negatives",
                 "--width", "--ipa-mask-weight", "--ipa-target", "--image-size", "--encoder-epochs", "--restarts",
                 "--restart-epochs", "--restart-lr", "--rcp-stage", "--encoder-from", "--policy-init", "--device",
                 "--amp", "--init", "--imagenet-weights", "--r3m-weights", "--init-from", "--max-steps-per-epoch",
                 "--rcp-norm", "--paste-backgrounds", "--ipa-fp32", "--ipa-autocast",  # (these four: added since,
                 "--variant"}  # and the variant)
    old_collect = {"--task", "--num-traj", "--out", "--seed", "--profile", "--workers", "--image-size"}
    for command, cls, old in (("train", TrainConfig, old_train), ("collect", CollectConfig, old_collect)):
        options = _options(command)
        assert {o for p in options.values() for o in p.opts + p.secondary_opts} == old, command
        for f in dataclasses.fields(cls):
            if f.metadata["cli"]:
                assert f.metadata["help"] in options[f.name].help and options[f.name].default is None, f.name
                for choice in f.metadata["choices"] or ():
                    assert str(choice) in options[f.name].help, (f.name, choice)
            else:
                assert f.name not in options, f.name
    assert _options("train")["max_steps_per_epoch"].hidden


def test_a_flag_not_given_leaves_the_value_to_the_profile(monkeypatch, tmp_path):
    import rcp_maniskill.training.loop

    got = []
    monkeypatch.setattr(rcp_maniskill.training.loop, "train", lambda cfg, *a, **kw: got.append(cfg) or {})
    result = rcp("train", "--profile", "smoke", "--method", "ssm", "--lr", "0.5", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    assert got == [TrainConfig.from_profile("smoke", method="ssm", lr=0.5)]
    result = rcp("train", "--out", tmp_path, "--paper-negatives")
    assert result.exit_code == 0, result.output
    assert got[-1] == TrainConfig.from_profile("cpu", cross_negatives=False)
    assert "--epochs 0 must be at least 1" in one_line_error(rcp("train", "--epochs", "0", "--out", tmp_path))


def test_docs_cli_md_is_what_the_cli_generates():
    from rcp_maniskill.cli.docs import cli_markdown

    assert (ROOT / "docs" / "cli.md").read_text() == cli_markdown(), (
        "docs/cli.md differs from the CLI: run `python -m rcp_maniskill.cli.docs docs/cli.md`")


def test_the_generated_reference_lists_every_visible_option_of_every_command():
    from rcp_maniskill.cli.docs import cli_markdown

    text = cli_markdown()
    group = typer.main.get_command(app)
    for name, cmd in group.commands.items():
        assert f"## rcp {name}\n" in text
        for p in cmd.params:
            if p.param_type_name == "option" and not p.hidden:
                assert f"`{' / '.join(p.opts + p.secondary_opts)}" in text, (name, p.name)
    assert "--restart-epochs INT" in text and "--max-steps-per-epoch" not in text


def test_no_list_of_allowed_values_is_retyped_outside_its_home():
    """Methods, profiles, tasks, distractor kinds and locations, default seeds: config/choices.py only."""
    patterns = [r'"rcp", "ssm", "r3m"', r'"smoke", "cpu", "paper"', r"ur5 \| panda", r"smoke \| cpu \| paper",
                r'"back_left", "back_right"', r'"none", "self", "franka"', r"rcp \| ssm \| r3m", r"= \(0, 1, 2\)"]
    home = ROOT / "rcp_maniskill" / "config" / "choices.py"
    for folder in ("rcp_maniskill", "cli", "tasks", "benchmarks", "experiments"):
        for path in (ROOT / folder).rglob("*.py"):
            if path == home:
                continue
            text = path.read_text()
            for pattern in patterns:
                assert not re.search(pattern, text), f"{path.relative_to(ROOT)} re-types {pattern}"
