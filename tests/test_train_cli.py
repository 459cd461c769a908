"""train.py's command line and configs: resolution order and clear errors on bad input, before any training."""

from __future__ import annotations

import dataclasses
import glob
import importlib.util
import os
import subprocess
import sys

import pytest
import yaml

from sb3_melts.cli.config import ConfigError, parse_key_values, parse_value
from sb3_melts.cli.experiment import ALGOS, Experiment
from sb3_melts.cli.main import main
from sb3_melts.cli.parser import make_parser
from sb3_melts.cli.resolve import build_experiments

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = sorted(glob.glob(os.path.join(ROOT, "configs", "*.yml")))


def error_of(argv: list[str]) -> str:
    with pytest.raises(ConfigError) as info:
        build_experiments(argv)
    return str(info.value)


def test_values_are_parsed_safely():
    assert parse_value("3e-4") == 3e-4
    assert parse_value("dict(net_arch=[64, 64])") == {"net_arch": [64, 64]}
    assert parse_value("[1, 'episode']") == [1, "episode"]
    assert parse_value("dpmm") == "dpmm"  # a bare word is a string
    assert parse_value("-2") == -2
    for code in ("__import__('os').system('true')", "open('x')", "(lambda: 1)()", "1 + 2", "dict(**x)"):
        with pytest.raises(ConfigError, match=r"only Python literals|Cannot parse|unpacking"):
            parse_value(code)
    with pytest.raises(ConfigError, match="key:value"):
        parse_key_values(["learning_rate=0.1"], "-params")


def test_cli_overrides_config_and_config_fills_the_rest(tmp_path):
    conf = tmp_path / "exp.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "algo": "sac",
                "env": "MeltsPoint-v0",
                "n_timesteps": 5000,
                "eval_freq": 1000,
                "hyperparams": {"learning_rate": 1e-3, "batch_size": 64, "train_freq": [1, "episode"]},
            }
        )
    )
    (exp,), _ = build_experiments(["--conf", str(conf), "-n", "700", "-params", "batch_size:32", "gamma:0.9"])
    assert (exp.algo, exp.env, exp.n_timesteps, exp.eval_freq) == ("sac", "MeltsPoint-v0", 700, 1000)
    assert exp.hyperparams == {"learning_rate": 1e-3, "batch_size": 32, "train_freq": (1, "episode"), "gamma": 0.9}
    experiments, _ = build_experiments(["--conf", str(conf), "--seeds", "0", "1", "2"])
    assert [e.seed for e in experiments] == [0, 1, 2]


def test_cli_groups_merge_key_by_key_into_the_configs(tmp_path):
    """-params task_inference_kwargs:dict(...) changes only the keys it names: the config's other keys of the group
    stay, as the config's stay over the preset's."""
    conf = tmp_path / "exp.yml"
    groups = {
        "task_inference_kwargs": {"encoder_hidden_dim": 64, "reconstruction": "episode"},
        "prior_kwargs": {"fit_recent": 5000},
    }
    conf.write_text(yaml.safe_dump({"algo": "melts_dpmm", "preset": "cpu_sized", "hyperparams": groups}))
    argv = [
        "--conf",
        str(conf),
        "-params",
        "task_inference_kwargs:dict(encoder_hidden_dim=32)",
        "policy_kwargs:dict(actor_critic_init='reference')",
    ]
    (exp,), _ = build_experiments(argv)
    tik = exp.hyperparams["task_inference_kwargs"]
    assert (tik["encoder_hidden_dim"], tik["reconstruction"], tik["batch_size"]) == (32, "episode", 256)
    assert exp.hyperparams["prior_kwargs"]["fit_recent"] == 5000
    assert exp.hyperparams["policy_kwargs"] == {"net_arch": [256, 256], "actor_critic_init": "reference"}
    # a non-group kwarg is still replaced whole
    (exp,), _ = build_experiments(["--conf", str(conf), "-params", "train_freq:(4, 'step')"])
    assert exp.hyperparams["train_freq"] == (4, "step")


def test_settings_left_out_of_the_command_line_and_the_config_get_the_experiments_defaults():
    (exp,), _ = build_experiments(["--algo", "sac", "-n", "100"])
    defaults = {f.name: f.default for f in dataclasses.fields(Experiment) if f.default is not dataclasses.MISSING}
    assert {name: getattr(exp, name) for name in defaults} == defaults


def test_baselines_set_aside_melts_only_kwargs():
    (exp,), _ = build_experiments(["--algo", "sac", "--preset", "cpu_sized", "-n", "100"])
    assert "context_size" in exp.ignored and "context_size" not in exp.hyperparams
    assert exp.hyperparams["policy_kwargs"] == {"net_arch": [256, 256]} and exp.hyperparams["gradient_steps"] == 256
    (melts,), _ = build_experiments(["--algo", "melts_dpmm", "--preset", "cpu_sized", "-n", "100"])
    assert melts.hyperparams["prior"] == "dpmm" and melts.hyperparams["context_size"] == 16 and not melts.ignored


def test_gauss_sets_aside_the_dpmms_fit_settings_of_a_shared_config():
    params = ["-params", "prior_kwargs:dict(fit_recent=500, fit_min_context=4, fit_interval=300)"]
    (gauss,), _ = build_experiments(["--algo", "melts_gauss", "--preset", "cpu_sized", "-n", "100", *params])
    assert gauss.ignored["prior_kwargs"] == {"fit_recent": 500, "fit_min_context": 4}
    kept = gauss.hyperparams["prior_kwargs"]
    assert kept["fit_interval"] == 300 and not {"fit_recent", "fit_min_context"} & set(kept)
    assert gauss.hyperparams["prior"] == "gauss"
    (dpmm,), _ = build_experiments(["--algo", "melts_dpmm", "--preset", "cpu_sized", "-n", "100", *params])
    assert {k: dpmm.hyperparams["prior_kwargs"][k] for k in ("fit_recent", "fit_min_context")} == {
        "fit_recent": 500,
        "fit_min_context": 4,
    }
    assert "prior_kwargs" not in dpmm.ignored


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--env", "MeltsPiont-v0"], "Unknown env id 'MeltsPiont-v0'. Did you mean 'MeltsPoint-v0'"),
        (["--env", "Nope-v9"], "melts_envs ids: MeltsPoint-v0"),
        (["--algo", "melts"], "Unknown algo 'melts'. Did you mean 'melts_dpmm' or 'melts_gauss'"),
        (["--algo", "ppo"], f"Valid choices: {', '.join(sorted(ALGOS))}"),
        (["--algo", "sac", "-params", "learnin_rate:0.1"], "Did you mean 'learning_rate'"),
        (["--algo", "sac", "-params", "batch_size:abc"], "Hyperparameter 'batch_size' must be int, got str 'abc'"),
        (["--algo", "sac", "-params", "batch_size:1.5"], "must be int, got float 1.5"),
        (["--algo", "melts_gauss", "-params", "prior:dpmm"], "contradicts"),
        (["--algo", "sac", "-params", "seed:3"], "Set .seed. with its own flag"),
        (
            ["--algo", "melts_dpmm", "-params", "task_inference_kwargs:dict(reconstruction='windw')"],
            r"task_inference_kwargs\['reconstruction'\] must be one of \('episode', 'window'\)",
        ),
        (["--algo", "melts_dpmm", "-params", "task_inference_ratio:2"], r"is now task_inference_kwargs\['ratio'\]"),
        (["--algo", "melts_dpmm", "-params", "train_freq:abc"], "must be int \\| tuple"),
        (["--vec-env", "threads"], "Valid choices: dummy, subproc"),
        (["--preset", "gpu"], "Valid choices: cpu_sized, none, reference, scaled_reference"),
        (["--eval-episodes", "0"], "--eval-episodes must be >= 1"),
        (["--save-freq", "0"], "--save-freq must be a positive"),
        (["--keep-checkpoints", "0"], "--keep-checkpoints must be >= 1, got 0"),
        (["--seed", "1", "--seeds", "2", "3"], "either --seed or --seeds"),
        (["--seeds", "1", "1"], "duplicates"),
        (["--env-kwargs", "n_test:0"], "Bad env kwargs|n_test|test tasks"),
        (["--env-kwargs", "split:test"], "must not set 'split'"),
        (["--env-kwargs", "colour:3"], "Bad env kwargs for MeltsPoint-v0"),
        (["--device", "tpu"], "--device must be 'auto', 'cpu', 'cuda', 'cuda:N' or a torch.device, got 'tpu'"),
        # nested types, checked against the constructor's annotations before any model exists
        (["-params", "train_freq:(0.5,'step')"], r"'train_freq' must be int \| tuple\[int, str\], got tuple \(0.5, 'step'\)"),
        (["-params", "train_freq:(5,'stp')"], r"Bad hyperparameters for --algo melts_dpmm .*stp"),
        (["-params", 'policy_kwargs:dict(net_arch="big")'], r"'policy_kwargs.net_arch' must be list\[int\] \| dict"),
        (["--algo", "sac", "-params", "policy_kwargs:dict(net_archh=[8])"], "policy_kwargs key .* Did you mean 'net_arch'"),
        (["--algo", "sac", "-params", "policy:MlpPolicyy"], "Unknown policy for sac .* Did you mean 'MlpPolicy'"),
        (["--algo", "sac", "-params", "action_noise:normal"], "'action_noise' must be ActionNoise | None, got str"),
        # values the model's own checks refuse, through one dry construction
        (["-params", "learning_rate:-1.0"], "Bad hyperparameters for --algo melts_dpmm .SACMelts.: learning_rate must be"),
        (["-params", "context_size:0"], "Bad hyperparameters .*context_size must be an integer >= 1, got 0"),
        (["--algo", "sac", "-params", "policy:CnnPolicy"], "Bad hyperparameters for --algo sac .SAC.: You should use NatureC"),
        # an env that is no task suite
        (["--env", "Pendulum-v1"], r"Pendulum-v1 is not a task suite \(PendulumEnv has no tasks\(split\)\).*MeltsPoint-v0"),
    ],
)
def test_bad_flag_values(argv, expected):
    import re

    assert re.search(expected, error_of(argv)), error_of(argv)


def test_cuda_requested_without_cuda():
    import torch as th

    if th.cuda.is_available():
        pytest.skip("CUDA is available here")
    assert "CUDA is not available" in error_of(["--device", "cuda"])


def test_bad_config_files(tmp_path):
    assert "does not exist" in error_of(["--conf", str(tmp_path / "missing.yml")])
    assert "is a directory" in error_of(["--conf", str(tmp_path)])
    broken = tmp_path / "broken.yml"
    broken.write_text("algo: [sac\n")
    assert "not valid YAML" in error_of(["--conf", str(broken)])
    listing = tmp_path / "list.yml"
    listing.write_text("- sac\n- sac_oracle\n")
    assert "must hold a mapping" in error_of(["--conf", str(listing)])
    typo = tmp_path / "typo.yml"
    typo.write_text("algo: sac\nhyperparameters: {}\n")
    assert "Did you mean 'hyperparams'" in error_of(["--conf", str(typo)])
    wrong = tmp_path / "wrong.yml"
    wrong.write_text("algo: sac\nn_timesteps: lots\n")
    assert "'n_timesteps'" in error_of(["--conf", str(wrong)]) and "must be int" in error_of(["--conf", str(wrong)])


def test_bad_resume_directories(tmp_path, capsys):
    def fails(argv: list[str]) -> str:
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        return capsys.readouterr().err

    assert "no such directory" in fails(["--resume", str(tmp_path / "gone")])
    assert "not a train.py run directory" in fails(["--resume", str(tmp_path)])
    run = tmp_path / "sac" / "MeltsPoint-v0_1"
    (run / "MeltsPoint-v0").mkdir(parents=True)
    (exp,), _ = build_experiments(["--algo", "sac", "-n", "100"])
    (run / "MeltsPoint-v0" / "config.yml").write_text(yaml.safe_dump(exp.as_dict()))
    assert "has no checkpoint (checkpoints/ckpt_*); was it run with --save-freq?" in fails(["--resume", str(run)])
    assert "was trained with algo 'sac', not 'melts_dpmm'" in fails(["--resume", str(run), "--algo", "melts_dpmm"])
    (run / "checkpoints" / "ckpt_50").mkdir(parents=True)
    (run / "checkpoints" / "ckpt_50" / "meta.json").write_text('{"format": "rl-zoo"}')
    (run / "checkpoints" / "latest").write_text("ckpt_50\n")
    assert "has format 'rl-zoo'" in fails(["--resume", str(run)])
    # flags a resumed run cannot apply are refused, not ignored
    for flags in (["--seed", "4"], ["-params", "gamma:0.9"], ["--n-envs", "2"], ["--env-kwargs", "n_test:3"], ["--ray"]):
        message = fails(["--resume", str(run), *flags])
        assert f"cannot apply {'/'.join(make_parser()._option_string_actions[flags[0]].option_strings)}" in message
        assert message.count("\n") == 1, message
    assert "--save-freq must be a positive" in fails(["--resume", str(run), "--save-freq", "0"])
    assert "-n must be a positive" in fails(["--resume", str(run), "-n", "0"])
    foreign = tmp_path / "foreign"
    (foreign / "x").mkdir(parents=True)
    (foreign / "x" / "config.yml").write_text("n_envs: 1\npolicy: MlpPolicy\n")  # an rl-zoo config
    assert "was not written by this train.py" in fails(["--resume", str(foreign)])


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--algo", "sac", "--env", "MeltsCheeta8-v0"], "Unknown env id 'MeltsCheeta8-v0'. Did you mean 'MeltsCheetah8-v0'"),
        (["-params", "learning_rate:-1.0"], "learning_rate must be a finite number > 0, got -1.0"),
        (["-params", "context_size:0"], "context_size must be an integer >= 1, got 0"),
    ],
)
def test_bad_input_fails_before_training_starts(tmp_path, argv, expected):
    """A subprocess with a bad value exits 2 with one line naming it and writes no run directory."""
    proc = subprocess.run(
        [sys.executable, os.path.join(ROOT, "train.py"), *argv, "-f", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("train.py: error: ") and expected in lines[0], proc.stderr
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("path", CONFIGS, ids=[os.path.basename(p) for p in CONFIGS])
def test_shipped_configs_resolve_for_every_algo(path):
    with open(path) as file:
        conf = yaml.safe_load(file)
    assert conf.get("description"), f"{path} needs a description of the experiment it reproduces"
    if conf["env"].startswith("MeltsML") and importlib.util.find_spec("metaworld") is None:
        pytest.skip(f'{os.path.basename(path)} needs the metaworld extra: pip install -e ".[metaworld]"')
    for algo in ALGOS:
        experiments, _ = build_experiments(["--conf", path, "--algo", algo])
        assert experiments[0].n_timesteps > 0 and experiments[0].algo == algo


def test_entry_points_and_module_layout():
    """train.py, python -m sb3_melts.train and the console script reach one main; the CLI modules stay small and import
    nothing from the entry modules (imports flow one way)."""
    import ast
    import configparser

    import sb3_melts.cli.main
    import sb3_melts.train

    assert sb3_melts.train.main is sb3_melts.cli.main.main
    setup = configparser.ConfigParser()
    setup.read(os.path.join(ROOT, "setup.cfg"))
    script = dict(line.split(" = ") for line in setup["options.entry_points"]["console_scripts"].strip().splitlines())[
        "sb3-melts-train"
    ]
    module, _, name = script.partition(":")
    assert getattr(__import__(module, fromlist=[name]), name) is sb3_melts.cli.main.main
    for args in (["train.py"], ["-m", "sb3_melts.train"]):
        proc = subprocess.run([sys.executable, *args, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0 and "--resume RUN_DIR" in proc.stdout, proc.stderr
    modules = [*glob.glob(os.path.join(ROOT, "sb3_melts", "cli", "*.py")), os.path.join(ROOT, "sb3_melts", "train.py")]
    modules += [os.path.join(ROOT, "sb3_melts", "common", f"{m}.py") for m in ("callbacks", "evaluation", "checkpoint")]
    for path in modules:
        with open(path) as file:
            source = file.read()
        assert source.count("\n") < 500, path
        imported = {node.module for node in ast.walk(ast.parse(source)) if isinstance(node, ast.ImportFrom) and node.module}
        assert "sb3_melts.train" not in imported, path


def test_run_ids_of_runs_started_together_differ(tmp_path, monkeypatch):
    """Two train.py processes on one log folder list it before either creates its run folder: the second must take
    the next id instead of failing (or sharing the first's folder)."""
    import sb3_melts.cli.run as run

    first = run.next_run_dir(str(tmp_path), "sac", "MeltsPoint-v0")
    real_listdir = os.listdir
    monkeypatch.setattr(run.os, "listdir", lambda path: [] if path.endswith("sac") else real_listdir(path))
    second = run.next_run_dir(str(tmp_path), "sac", "MeltsPoint-v0")
    assert os.path.basename(first) == "MeltsPoint-v0_1"
    assert os.path.basename(second) == "MeltsPoint-v0_2"
    assert os.path.isdir(second)
