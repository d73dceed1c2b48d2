"""The experiment config: validation, overrides, the experiments/ files and their Table 2 values."""

from __future__ import annotations

import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import EXPERIMENTS
from pydantic import ValidationError
from stable_baselines3 import DQN

from harness.config.errors import ConfigError
from harness.config.learner_table import ALGORITHMS, SB3_ALGORITHMS
from harness.config.loader import apply_overrides, load_config, parse_override, read_yaml, set_dotted, validate
from harness.config.schema import ExperimentConfig
from harness.config.sections import algorithm_class
from harness.learners import RUNNER_KINDS, RUNNERS


def _write(path: Path, data: dict | str) -> Path:
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    return path


def _error(data: dict) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        validate(data, "exp.yaml")
    return info.value


# --- the experiments/ files -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["m1", "m2"])
def test_paper_configs_hold_table2_values(name):
    config = load_config(EXPERIMENTS / f"{name}.yaml")
    assert config.algo == "dqn"
    assert config.env.id == f"GridNav-{name.upper()}-v0"
    assert config.dqn.learning_rate == 0.01
    assert config.dqn.buffer_size == 20000
    assert config.dqn.batch_size == 32
    assert config.dqn.gamma == 0.95
    assert config.dqn.loss == "mse"
    assert config.exploration.schedule == "exponential"
    assert config.exploration.initial == 0.9  # the paper's "exploration factor"
    assert config.policy.net_arch == [128, 128]
    assert config.policy.activation == "relu"


@pytest.mark.parametrize("name", ["m1", "m2"])
def test_classic_dqn_configs_are_sb3_dqn_defaults(name):
    config = load_config(EXPERIMENTS / f"{name}-dqn-classic.yaml")
    defaults = {k: p.default for k, p in inspect.signature(DQN.__init__).parameters.items()}
    assert config.algo == "dqn"
    assert config.dqn.loss == "huber"  # SB3 hard-codes smooth_l1_loss
    for key in ("learning_rate", "buffer_size", "batch_size", "gamma", "train_freq", "gradient_steps",
                "learning_starts", "target_update_interval", "tau", "max_grad_norm"):
        assert getattr(config.dqn, key) == defaults[key], key
    assert config.exploration.schedule == "linear"
    assert config.exploration.initial == defaults["exploration_initial_eps"]
    assert config.exploration.final == defaults["exploration_final_eps"]
    assert config.policy.net_arch == [64, 64]  # SB3's MlpPolicy default for DQN


@pytest.mark.parametrize("name", ["m1", "m2"])
def test_qlearning_configs_use_tabular_q_learning(name):
    config = load_config(EXPERIMENTS / f"{name}-qlearning.yaml")
    assert config.algo == "qlearning"
    assert config.env.id == f"GridNav-{name.upper()}-v0"
    assert config.qlearning.gamma == 0.95
    assert config.exploration.initial == 0.9


def test_defaults_are_the_paper_setting():
    config = ExperimentConfig(name="x")
    assert (config.dqn.learning_rate, config.dqn.gamma, config.dqn.buffer_size, config.dqn.batch_size) == (
        0.01, 0.95, 20000, 32)
    assert config.dqn.loss == "mse"
    assert config.policy.net_arch == [128, 128]
    assert config.exploration.initial == 0.9
    assert config.early_stop is False
    assert config.torch_threads == 1


def test_convergence_defaults_are_todays_greedy_window():
    convergence = ExperimentConfig(name="x").convergence
    assert (convergence.definition, convergence.window, convergence.fraction, convergence.tolerance) == (
        "greedy_window", 20, 0.9, 0.1)


@pytest.mark.parametrize("definition", ["first_success", "first_greedy_success", "greedy_window",
                                        "training_window"])
def test_early_stop_takes_every_definition_decided_during_the_run(definition):
    config = validate({"name": "x", "early_stop": True, "convergence": {"definition": definition}}, "exp.yaml")
    assert config.early_stop and config.convergence.definition == definition


def test_stable_steps_without_early_stop_is_accepted():
    config = validate({"name": "x", "convergence": {"definition": "stable_steps"}}, "exp.yaml")
    assert config.convergence.definition == "stable_steps"


# --- round trip -----------------------------------------------------------------------------------------


def test_to_yaml_loads_back_to_an_equal_config(tmp_path):
    config = validate({"name": "round", "seed": 4, "algo": "qlearning", "env": {"kwargs": {"on_collision": "stay"}},
                       "policy": {"net_arch": [8, 16]}, "budget": {"episodes": 7, "timesteps": None}}, "x")
    assert validate(yaml.safe_load(config.to_yaml()), "y") == config
    assert load_config(_write(tmp_path / "c.yaml", config.to_yaml())) == config


# --- rejections -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "key", "problem"),
    [
        ({"name": "x", "dqn": {"lerning_rate": 0.1}}, "dqn.lerning_rate",
         "unknown key; did you mean dqn.learning_rate?"),
        ({"name": "x", "colour": "red"}, "colour", "unknown key."),
        ({"seed": 1}, "name", "required key is missing."),
        ({"name": "x", "dqn": {"batch_size": "many"}}, "dqn.batch_size", "valid integer"),
        ({"name": "x", "policy": {"net_arch": [64, "x"]}}, "policy.net_arch.1", "valid integer"),
        ({"name": "x", "early_stop": "maybe"}, "early_stop", "valid boolean"),
        ({"name": "x", "dqn": 5}, "dqn", "valid dictionary"),
        ({"name": "x", "dqn": {"gamma": 1.5}}, "dqn.gamma", "less than or equal to 1"),
        ({"name": "x", "dqn": {"learning_rate": 0}}, "dqn.learning_rate", "greater than 0"),
        ({"name": "x", "exploration": {"initial": -0.1}}, "exploration.initial", "greater than or equal to 0"),
        ({"name": "x", "budget": {"episodes": 0}}, "budget.episodes", "greater than or equal to 1"),
        ({"name": "x", "seed": -1}, "seed", "greater than or equal to 0"),
        ({"name": "x", "seed": 2**32}, "seed", "less than or equal to 4294967295"),
        ({"name": "x", "policy": {"net_arch": [64, 0]}}, "policy.net_arch", "every layer size must be >= 1"),
        ({"name": "x", "budget": {"episodes": None, "timesteps": None}}, "budget", "set at least one"),
        ({"name": "x", "algo": "sacc"}, "algo", "unknown algorithm 'sacc'"),
        ({"name": "x", "policy": {"activation": "swish"}}, "policy.activation", "unknown activation 'swish'"),
        ({"name": "x", "dqn": {"loss": "l1"}}, "dqn.loss", "unknown loss 'l1'"),
        ({"name": "x", "exploration": {"schedule": "cosine"}}, "exploration.schedule", "'exponential' or 'linear'"),
        ({"name": "bad name/"}, "name", "should match pattern"),
        ({"name": "x", "convergence": {"definition": "paper"}}, "convergence.definition",
         "unknown convergence definition 'paper'; choose one of ['first_greedy_success', 'first_success', "
         "'greedy_window', 'stable_steps', 'training_window']"),
        ({"name": "x", "convergence": {"fraction": 0}}, "convergence.fraction", "greater than 0"),
        ({"name": "x", "convergence": {"fraction": 1.5}}, "convergence.fraction", "less than or equal to 1"),
        ({"name": "x", "convergence": {"tolerance": -0.1}}, "convergence.tolerance", "greater than or equal to 0"),
        ({"name": "x", "convergence": {"window": 0}}, "convergence.window", "greater than or equal to 1"),
        ({"name": "x", "convergence": {"tolerence": 0.1}}, "convergence.tolerence",
         "unknown key; did you mean convergence.tolerance?"),
        ({"name": "x", "early_stop": True, "convergence": {"definition": "stable_steps"}}, "early_stop",
         "cannot stop early on convergence.definition 'stable_steps', which only the whole run decides"),
    ],
)
def test_validate_names_the_key_and_the_problem(data, key, problem):
    error = _error(data)
    assert error.source == "exp.yaml"
    assert error.key == key
    assert problem in error.problem
    assert error.line().startswith(f"error: exp.yaml: {key}: ")


def test_config_error_line_without_key_names_only_the_file():
    assert ConfigError("a.yaml", "", "file not found.").line() == "error: a.yaml: file not found."
    assert ConfigError("a.yaml", "dqn.gamma", "too big.").line() == "error: a.yaml: dqn.gamma: too big."


def test_read_yaml_rejects_malformed_yaml_with_its_line(tmp_path):
    path = _write(tmp_path / "bad.yaml", "name: x\ndqn: {learning_rate: [0.1\n")
    with pytest.raises(ConfigError) as info:
        read_yaml(path)
    assert info.value.source == str(path)
    assert info.value.key == ""
    assert info.value.problem.startswith("malformed YAML at line ")


@pytest.mark.parametrize("text", ["- a\n- b\n", "just text\n", ""])
def test_read_yaml_rejects_a_file_that_is_not_a_mapping(tmp_path, text):
    with pytest.raises(ConfigError, match="expected a YAML mapping"):
        read_yaml(_write(tmp_path / "list.yaml", text))


def test_read_yaml_rejects_a_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        read_yaml(tmp_path / "nowhere.yaml")


def test_yaml_tags_are_not_constructed(tmp_path):
    # The loader refuses Python object tags: a config is data, never code.
    path = _write(tmp_path / "evil.yaml", "name: !!python/object/apply:os.system ['echo hi']\n")
    unsupported = re.escape("unsupported YAML tag '!!python/object/apply:os.system' at line 1")
    with pytest.raises(ConfigError, match=unsupported):
        read_yaml(path)


# --- --set overrides ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("dqn.learning_rate=0.1", ("dqn.learning_rate", 0.1)),
        ("early_stop=true", ("early_stop", True)),
        ("policy.net_arch=[64,64]", ("policy.net_arch", [64, 64])),
        ("budget.timesteps=null", ("budget.timesteps", None)),
        ("budget.timesteps=", ("budget.timesteps", None)),
        ("name=m1-again", ("name", "m1-again")),
        ("env.kwargs.map=S..G", ("env.kwargs.map", "S..G")),
        ("seed=3", ("seed", 3)),
        (" dqn.loss = huber", ("dqn.loss", "huber")),
        ("a.b=x=y", ("a.b", "x=y")),  # only the first '=' separates
    ],
)
def test_parse_override_reads_the_value_as_a_yaml_scalar(text, expected):
    assert parse_override(text) == expected


@pytest.mark.parametrize("text", ["dqn.learning_rate", "=0.1", " =1"])
def test_parse_override_rejects_text_without_key_and_value(text):
    with pytest.raises(ConfigError) as info:
        parse_override(text)
    assert info.value.source == "--set"
    assert "expected KEY=VALUE" in info.value.problem


def test_parse_override_rejects_unparsable_yaml_value():
    with pytest.raises(ConfigError) as info:
        parse_override("policy.net_arch=[64,")
    assert (info.value.source, info.value.key) == ("--set", "policy.net_arch")


def test_set_dotted_creates_mappings_on_the_way():
    data: dict = {"name": "x"}
    set_dotted(data, "env.kwargs.max_episode_steps", 50)
    assert data == {"name": "x", "env": {"kwargs": {"max_episode_steps": 50}}}


def test_set_dotted_below_a_scalar_names_the_scalar_key():
    with pytest.raises(ConfigError) as info:
        set_dotted({"name": "x", "dqn": {"gamma": 0.9}}, "dqn.gamma.x", 1)
    assert (info.value.source, info.value.key) == ("--set", "dqn.gamma")


def test_apply_overrides_leaves_the_input_untouched():
    data = {"name": "x", "dqn": {"gamma": 0.9}}
    out = apply_overrides(data, {"dqn.gamma": 0.5, "dqn.loss": "huber"})
    assert out == {"name": "x", "dqn": {"gamma": 0.5, "loss": "huber"}}
    assert data == {"name": "x", "dqn": {"gamma": 0.9}}


def test_load_config_applies_overrides_before_validation(tmp_path):
    path = _write(tmp_path / "c.yaml", {"name": "x", "dqn": {"learning_rate": 0.01}})
    config = load_config(path, {"dqn.learning_rate": 0.1, "early_stop": True, "policy.net_arch": [64, 64]})
    assert config.dqn.learning_rate == 0.1
    assert config.early_stop is True
    assert config.policy.net_arch == [64, 64]
    with pytest.raises(ConfigError) as info:
        load_config(path, {"dqn.gamma": 2})
    assert (info.value.source, info.value.key) == ("--set", "dqn.gamma")  # the override is to blame, not the file


def test_load_config_resolves_a_relative_map_file_against_the_config_folder(tmp_path):
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "tiny.txt").write_text("S..G\n", encoding="utf-8")
    path = _write(tmp_path / "c.yaml", {"name": "x", "env": {"id": "GridNav-v0", "kwargs": {"map": "maps/tiny.txt"}}})
    config = load_config(path)
    assert config.env.kwargs["map"] == str((tmp_path / "maps" / "tiny.txt").resolve())


def test_load_config_leaves_builtin_names_and_map_text_alone(tmp_path):
    for spec in ("m2", "S.G\n..."):
        path = _write(tmp_path / "c.yaml", {"name": "x", "env": {"id": "GridNav-v0", "kwargs": {"map": spec}}})
        assert load_config(path).env.kwargs["map"] == spec


# --- validated once -------------------------------------------------------------------------------


def test_a_config_object_cannot_break_a_cross_field_rule() -> None:
    # The rules between keys are the model's own validator, so no caller (a report, a test, a script) can build
    # a config that `validate` would refuse by calling the model directly.
    with pytest.raises(ValidationError):
        ExperimentConfig(name="x", algo="dqn", env={"n_envs": 2})
    error = _error({"name": "x", "algo": "ppo", "aids": {"mask_target": True}, "budget": {"timesteps": 100}})
    assert (error.key, error.problem) == ("aids.mask_target", "does not apply to ppo: the masked TD target is the "
                                          "paper's DQN and Q-learning option.")
    assert _error({"name": "x", "algo": "qlearning", "env": {"n_envs": 3}}).key == "env.n_envs"


def test_with_seed_checks_the_seed_alone_and_keeps_everything_else(monkeypatch: pytest.MonkeyPatch) -> None:
    config = load_config(EXPERIMENTS / "m1.yaml")
    calls: list[str] = []
    monkeypatch.setattr("harness.config.schema.algorithm_problem", lambda c: calls.append(c.name))
    seeded = config.with_seed(7)
    assert seeded.seed == 7 and config.seed == 0
    assert seeded.model_copy(update={"seed": 0}) == config
    assert calls == []  # the validated rest is not validated again
    for bad in (-1, 2**32, "5", True):
        with pytest.raises(ConfigError) as info:
            config.with_seed(bad)
        assert (info.value.source, info.value.key) == ("--seed", "seed")


# --- the table of learners --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_every_learner_of_the_table_has_a_config_section_and_a_runner(name):
    """One entry of `harness.config.learner_table.ALGORITHMS` is all a learner needs: ``algo`` takes its name, the
    config has its section (an SB3 one: its class's keywords, as given) and the runners its training function."""
    algorithm = ALGORITHMS[name]
    section = {"learning_rate": 0.01} if algorithm.sb3 else {}
    config = validate({"name": "x", "algo": name, **({name: section} if section else {})}, "exp.yaml")
    assert name in ExperimentConfig.model_fields
    assert config.section == section
    assert RUNNERS[name] is RUNNER_KINDS[algorithm.runner]
    assert (name in SB3_ALGORITHMS) == algorithm.sb3


@pytest.mark.parametrize("name", SB3_ALGORITHMS)
def test_an_sb3_learner_of_the_table_names_its_library_s_class(name):
    cls = algorithm_class(name)
    assert cls.__name__ == ALGORITHMS[name].class_name
    assert cls.__module__.split(".")[0] == ALGORITHMS[name].library


def test_the_sb3_sections_follow_the_paper_s_learners_in_the_table_s_order():
    fields = list(ExperimentConfig.model_fields)
    assert fields[fields.index("qlearning") + 1:fields.index("policy")] == list(SB3_ALGORITHMS)


def test_reading_a_config_does_not_import_sb3_contrib():
    code = ("import sys; from harness.config.loader import load_config; "
            "load_config('experiments/m1-qlearning.yaml'); load_config('experiments/sota/m1-ppo.yaml'); "
            "print('sb3_contrib' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], cwd=EXPERIMENTS.parent, capture_output=True, text=True,
                          timeout=120, check=True)
    assert done.stdout.strip() == "False"
