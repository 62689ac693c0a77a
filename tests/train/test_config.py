"""Training configs: to_dict / from_dict round trips, strict keys, conversions, PPO validation,
registry names checked at config time."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf
from training_runs import subprocess_env

from physanim_jax.cli import main
from physanim_jax.env.config import EnvConfig, RewardConfig
from physanim_jax.ragdoll.config import RagdollConfig
from physanim_jax.train.config import (
    ACTIVATIONS,
    ExperimentConfig,
    PPOConfig,
    RigSource,
    TrainConfig,
    from_dict,
    to_dict,
)


def _json_round_trip(config: TrainConfig) -> TrainConfig:
    """Through JSON text, as a checkpoint stores it: tuples come back as lists first."""
    return from_dict(TrainConfig, json.loads(json.dumps(to_dict(config))))


def _tuple_fields(obj, where=""):
    """(path, value) of every field declared as a tuple, recursively."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from _tuple_fields(v, f"{where}{f.name}.")
        elif str(f.type).startswith("tuple"):
            yield f"{where}{f.name}", v


def test_to_dict_is_plain():
    d = to_dict(TrainConfig())
    assert set(d) == {"rig", "ragdoll", "env", "ppo", "experiment"}
    assert d["ppo"]["policy_hidden"] == [256, 256]
    assert d["env"]["reward_config"]["pos_scale"] == 7.37
    assert d["rig"] == {"path": None, "motions": [], "scale": None, "mirror": True, "symmetry": []}
    assert isinstance(d["ragdoll"]["prune"], list)
    assert json.loads(json.dumps(d)) == d


def test_defaults_round_trip():
    assert from_dict(TrainConfig, to_dict(TrainConfig())) == TrainConfig()
    assert _json_round_trip(TrainConfig()) == TrainConfig()
    assert from_dict(TrainConfig, {}) == TrainConfig()


def test_modified_round_trip_restores_tuples():
    config = TrainConfig(
        rig=RigSource(path="walk.bvh", motions=("run.bvh", "jump.bvh"), scale=0.01, mirror=False, symmetry=("Hand_a=Hand_b",)),
        ragdoll=RagdollConfig(prune=("finger",), keep=("LeftHand",), omega=30.0),
        env=EnvConfig(reward_config=RewardConfig(pos_scale=3.5), observed_bodies=("Hips", "Head"), episode_steps=300),
        ppo=PPOConfig(num_envs=64, policy_hidden=(64, 32, 16), value_hidden=(128,), activation="tanh", lr_schedule="constant"),
        experiment=ExperimentConfig(seed=7, tensorboard=False),
    )
    back = _json_round_trip(config)
    assert back == config
    assert back.env.reward_config.pos_scale == 3.5
    assert back.ppo.policy_hidden == (64, 32, 16)
    paths = dict(_tuple_fields(back))
    assert {
        "rig.motions",
        "rig.symmetry",
        "ragdoll.prune",
        "ragdoll.keep",
        "env.observed_bodies",
        "ppo.policy_hidden",
        "ppo.value_hidden",
    } <= set(paths)
    for path, value in paths.items():
        assert type(value) is tuple, path


def test_partial_nested_dict_keeps_other_defaults():
    config = from_dict(TrainConfig, {"ppo": {"gamma": 0.9}, "env": {"reward_config": {"com_scale": 2.0}}})
    assert config.ppo == dataclasses.replace(PPOConfig(), gamma=0.9)
    assert config.env == dataclasses.replace(EnvConfig(), reward_config=dataclasses.replace(RewardConfig(), com_scale=2.0))
    assert config.rig == RigSource() and config.ragdoll == RagdollConfig() and config.experiment == ExperimentConfig()


@pytest.mark.parametrize(
    "data, where, key",
    [
        ({"bogus": 1}, "TrainConfig", "bogus"),
        ({"ppo": {"learning_rat": 1e-3}}, "ppo", "learning_rat"),
        ({"env": {"reward_config": {"pos": 1.0}}}, "env.reward_config", "pos"),
    ],
)
def test_unknown_key_raises_naming_its_path(data, where, key):
    with pytest.raises(ValueError, match=rf"config {where}: unknown keys \['{key}'\]"):
        from_dict(TrainConfig, data)


def test_non_mapping_section_raises():
    with pytest.raises(ValueError, match=r"config ppo: expected a mapping, got int"):
        from_dict(TrainConfig, {"ppo": 3})


def test_int_for_float_becomes_float():
    config = from_dict(
        TrainConfig, {"ppo": {"learning_rate": 1, "gamma": 1}, "rig": {"scale": 2}, "env": {"reward_config": {"fall_slope": 2}}}
    )
    for value in (config.ppo.learning_rate, config.ppo.gamma, config.rig.scale, config.env.reward_config.fall_slope):
        assert type(value) is float
    assert config.ppo.learning_rate == 1.0 and config.rig.scale == 2.0
    # int fields stay int, bools stay bools.
    config = from_dict(TrainConfig, {"ppo": {"num_envs": 64, "normalize_observations": False}})
    assert type(config.ppo.num_envs) is int and config.ppo.normalize_observations is False


def test_none_for_optional_fields():
    config = from_dict(TrainConfig, {"rig": {"path": None, "scale": None}})
    assert config.rig.path is None and config.rig.scale is None
    config = from_dict(TrainConfig, {"rig": {"path": "a.usd", "scale": 0.5}})
    assert config.rig == RigSource(path="a.usd", scale=0.5)


def test_ppo_batch_size():
    assert PPOConfig(num_envs=16, unroll_length=8, num_minibatches=4).batch_size == 128
    assert PPOConfig().batch_size == 256 * 32


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_envs": 3, "unroll_length": 5, "num_minibatches": 4}, r"\(15\) must be divisible by num_minibatches \(4\)"),
        ({"lr_schedule": "cosine"}, "lr_schedule"),
        ({"activation": "gelu"}, "activation"),
        ({"num_envs": 0}, ">= 1"),
        ({"num_epochs": 0}, ">= 1"),
        ({"num_minibatches": 0}, ">= 1"),
    ],
)
def test_ppo_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PPOConfig(**kwargs)


def test_validation_also_runs_from_dict():
    with pytest.raises(ValueError, match="activation"):
        from_dict(TrainConfig, {"ppo": {"activation": "gelu"}})


@pytest.mark.parametrize(
    "key, value, choices",
    [
        ("physics", "mjxx", "['auto', 'mujoco', 'mjx']"),
        ("reward", "drekon", "['drecon']"),
        ("termination", "falls", "['drecon']"),
        ("observation", "pose", "['drecon', 'drecon_pose']"),
    ],
)
def test_a_misspelt_env_name_lists_the_choices(key, value, choices):
    with pytest.raises(ValueError) as e:
        from_dict(TrainConfig, {"env": {key: value}})
    assert str(e.value) == f"env.{key} must be one of {choices}, got {value!r}"


def test_every_registered_name_is_accepted():
    from physanim_jax.env.config import PHYSICS_BACKENDS
    from physanim_jax.env.observations import OBSERVATIONS
    from physanim_jax.env.rewards import REWARDS
    from physanim_jax.env.termination import TERMINATIONS

    for key, names in (("physics", PHYSICS_BACKENDS), ("reward", REWARDS), ("termination", TERMINATIONS), ("observation", OBSERVATIONS)):
        for name in names:
            assert getattr(EnvConfig(**{key: name}), key) == name


@pytest.mark.parametrize(
    "override, error",
    [
        ("env.physics=mjxx", "env.physics must be one of ['auto', 'mujoco', 'mjx'], got 'mjxx'"),
        ("env.reward=drekon", "env.reward must be one of ['drecon'], got 'drekon'"),
        ("env.termination=falls", "env.termination must be one of ['drecon'], got 'falls'"),
    ],
)
def test_a_misspelt_name_on_the_train_command_line_is_one_line(override, error, tmp_path):
    # As a user runs it: Hydra composes (a string is a string), the dataclass refuses the name.
    cmd = [sys.executable, "-m", "physanim_jax.cli", "train", override]
    proc = subprocess.run(cmd, env=subprocess_env(), cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert proc.stderr.strip().splitlines() == [f"physanim train: error: {error}"]


@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_every_activation_is_accepted_and_has_a_function(activation):
    from physanim_jax.train.networks import ACTIVATION_FNS

    assert PPOConfig(activation=activation).activation == activation
    assert activation in ACTIVATION_FNS


CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SECTIONS = {"rig": RigSource, "ragdoll": RagdollConfig, "env": EnvConfig, "ppo": PPOConfig, "experiment": ExperimentConfig}


def _yaml(path: Path) -> dict:
    return OmegaConf.to_container(OmegaConf.load(path), resolve=False)


def test_default_yaml_groups_restate_nothing():
    """train.yaml's default option of each group changes nothing: the dataclass is the one place
    defaults live (a default file may only pin a value it already has, the rig's null path)."""
    chosen = {k: v for entry in _yaml(CONFIGS / "train.yaml")["defaults"] if isinstance(entry, dict) for k, v in entry.items()}
    assert set(chosen) == set(SECTIONS)
    for group, cls in SECTIONS.items():
        data = _yaml(CONFIGS / group / f"{chosen[group]}.yaml")
        assert from_dict(cls, data, group) == cls() and len(data) <= 1, group


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*/*.yaml")), ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_presets_hold_only_what_they_change(path):
    defaults = to_dict(SECTIONS[path.parent.name]())
    same = [k for k, v in _yaml(path).items() if defaults[k] == v and path.stem != "cmu_walk"]
    assert not same, f"{path} restates defaults: {same}"


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*/*.yaml")), ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_every_yaml_option_loads(path):
    data = _yaml(path)
    cls = SECTIONS[path.parent.name]
    assert isinstance(from_dict(cls, data, path.parent.name), cls)


def test_a_string_for_a_list_or_a_bool_for_a_number_is_an_error():
    with pytest.raises(ValueError, match="rig.motions"):
        from_dict(TrainConfig, {"rig": {"motions": "run.bvh"}})
    with pytest.raises(ValueError, match="ppo.learning_rate"):
        from_dict(TrainConfig, {"ppo": {"learning_rate": True}})


def test_presets_of_the_working_folder_are_found(tmp_path, monkeypatch, capsys):
    (tmp_path / "configs" / "ppo").mkdir(parents=True)
    (tmp_path / "configs" / "ppo" / "mine.yaml").write_text("num_envs: 32\n")
    (tmp_path / "configs" / "ppo" / "small.yaml").write_text("num_envs: 8\n")
    monkeypatch.chdir(tmp_path)
    # --cfg job: Hydra prints the composed config and stops before the task runs.
    assert main(["train", "--cfg", "job", "ppo=mine"]) == 0
    out, err = capsys.readouterr()
    assert yaml.safe_load(out)["ppo"]["num_envs"] == 32
    assert "ppo/small.yaml" in err and "not used" in err  # the bundled small.yaml comes first
    assert main(["train", "--cfg", "job", "ppo=small"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["ppo"]["num_envs"] == 64
