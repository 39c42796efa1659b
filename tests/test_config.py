import argparse
import json
import subprocess
import sys

import pytest

from common.config import POMDP_LEVELS, PRESETS, ConfigError, RunConfig, from_dict, preset, set_field
from common.run.cli import add_config_arguments, config_from_args


def parse(argv):
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    return config_from_args(parser.parse_args(argv))


def test_presets_match_the_paper():
    bagsac = preset("bagsac").validate()
    assert (bagsac.guidance.mode, bagsac.guidance.lambda_min, bagsac.guidance.lambda_max) == \
        ("adaptive", 0.01, 0.5)
    assert (bagsac.ensemble.num_members, bagsac.guidance.warmup_steps,
            bagsac.pomdp.history_length) == (5, 800, 3)
    assert bagsac.ensemble.target == "obs"
    assert preset("bagsac-state").ensemble.target == "state"
    sac = preset("sac").validate()
    assert (sac.sac.guided, sac.pomdp.history_length, sac.guidance.mode) == (False, 1, "none")
    assert preset("gsac").guidance.lambda_fixed == 0.1
    assert preset("fixed").guidance.lambda_fixed == 0.01
    assert preset("linear").guidance.mode == "linear"
    assert preset("threshold").guidance.mode == "threshold"
    shared = preset("fixed").sac
    assert (shared.hidden_size, shared.num_layers, shared.lr, shared.gamma, shared.buffer_size,
            shared.batch_size, shared.tau) == (128, 2, 3e-4, 0.99, 50_000, 256, 0.005)
    for name in PRESETS:
        preset(name).validate()


def test_config_round_trips_through_json():
    cfg = preset("bagsac-state", level="severe", seed=123).validate()
    cfg.run_id = "x"
    again = from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg


@pytest.mark.parametrize("argv, field", [
    (["--set", "guidance.lambda_min=0.9"], "guidance.lambda_min"),
    (["--set", "sac.gamma=1.5"], "sac.gamma"),
    (["--set", "sac.lrr=1"], "sac.lrr"),
    (["--set", "sac.batch_size=abc"], "sac.batch_size"),
    (["--set", "pomdp.occlusion_mode=bursty"], "pomdp.occlusion_mode"),
    (["--set", "ensemble.num_members=0"], "ensemble.num_members"),
    (["--set", "ensemble.enabled=false"], "ensemble.enabled"),
    (["--set", "env.highway_config={\"observation\": {}}"], "env.highway_config.observation"),
    (["--method", "sac", "--set", "guidance.mode=fixed"], "guidance.mode"),
    (["--env", "highway-v9"], "env.env_id"),
    (["--steps", "0"], "train.total_steps"),
    (["--run-id", "a/b"], "run_id"),
    (["--set", "cluster.actor_share=0.5"], "cluster.actor_share"),
    (["--set", "cluster.inbox_capacity=0"], "cluster.inbox_capacity"),
    (["--set", "cluster.secure=maybe"], "cluster.secure"),
    (["--set", "pomdp.occlusion_mode=markov", "--set", "pomdp.occlusion_prob=0.8",
      "--set", "pomdp.mean_burst_length=2"], "pomdp.mean_burst_length"),
    (["--level", "blackout", "--set", "pomdp.occlusion_mode=iid"], "pomdp.occlusion_mode"),
    (["--set", "pomdp.occlusion_mode=blackout", "--set", "pomdp.blind_occlusion_prob=1.0"],
     "pomdp.blind_occlusion_prob"),
    (["--set", "pomdp.occlusion_mode=blackout", "--set", "pomdp.mean_blind_steps=0.5"],
     "pomdp.mean_blind_steps"),
    (["--set", "pomdp.occlusion_mode=blackout", "--set", "pomdp.blind_noise_std=-1"],
     "pomdp.blind_noise_std"),
])
def test_bad_values_name_the_field(argv, field):
    with pytest.raises(ConfigError) as info:
        parse(argv)
    assert str(info.value).startswith(field)


def test_overrides_are_typed():
    cfg = parse(["--method", "gsac", "--level", "severe", "--seed", "3", "--set",
                 "guidance.lambda_fixed=0.2", "--set", "ensemble.enabled=false"])
    assert cfg.guidance.lambda_fixed == 0.2 and cfg.ensemble.enabled is False
    assert cfg.pomdp.sigma == 0.10 and cfg.pomdp.p_occlude == 0.50 and cfg.train.seed == 3
    assert cfg.run_id.startswith("gsac-severe-fast-s3-")


def test_saved_config_refuses_a_different_method(tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps(preset("bagsac").to_dict()))
    assert parse(["--config", str(path)]).method == "bagsac"
    with pytest.raises(ConfigError, match="^method"):
        parse(["--config", str(path), "--method", "sac"])


def test_set_field_rejects_sections():
    with pytest.raises(ConfigError, match="^sac: is a section"):
        set_field(RunConfig(), "sac", "1")


def test_cli_prints_one_line_and_exits_2():
    proc = subprocess.run([sys.executable, "-m", "services.serial", "--set", "sac.tau=0"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["config error: sac.tau: must be in (0, 1], got 0.0"]


def test_accelerated_mode_is_refused_on_another_highway_env(monkeypatch):
    from common.env import spec
    from common.env.pomdp import make_highway

    monkeypatch.setattr(spec, "highway_env_version", lambda: "1.10.1")
    with pytest.raises(ConfigError) as info:
        parse([])
    message = str(info.value)
    assert message.startswith("env.accelerated:") and "\n" not in message
    assert "1.12.1" in message and "1.10.1" in message and "--set env.accelerated=false" in message
    with pytest.raises(ConfigError, match="^env.accelerated:"):
        make_highway(preset("bagsac").env)
    cfg = parse(["--set", "env.accelerated=false"])
    assert cfg.env.accelerated is False
    make_highway(cfg.env).close()  # stock highway-env still runs


def test_the_blackout_level_is_mild_clear_spells_with_blind_ones():
    cfg = parse(["--level", "blackout", "--method", "linear"])
    assert cfg.pomdp.occlusion_mode == "blackout" and cfg.run_id.startswith("linear-blackout-")
    assert (cfg.pomdp.sigma, cfg.pomdp.p_occlude) == POMDP_LEVELS["mild"]
    assert cfg.pomdp.max_sigma == cfg.pomdp.blind_noise_std == 0.10


def test_every_program_shares_one_default_run_and_prints_or_lists_its_config(capsys):
    from common.run.cli import DEFAULT_RUN
    from services.serial.__main__ import main as serial_main

    with pytest.raises(SystemExit) as done:
        serial_main(["--print-config", "--set", "guidance.lambda_max=0.3"])
    assert done.value.code == 0
    cfg = json.loads(capsys.readouterr().out)
    assert (cfg["method"], cfg["pomdp"]["level"], cfg["env"]["env_id"], cfg["train"]["seed"],
            cfg["train"]["total_steps"]) == tuple(DEFAULT_RUN.values())
    assert cfg["guidance"]["lambda_max"] == 0.3
    with pytest.raises(SystemExit):
        serial_main(["--list-fields", "--level", "severe"])
    fields = {line.split()[0]: line.split()[1:] for line in capsys.readouterr().out.splitlines()}
    assert fields["pomdp.level"] == ["str", '"severe"'] and fields["sac.gamma"] == ["float", "0.99"]
    assert fields["ensemble.train_start"] == ["int", "0"]


def test_the_launcher_starts_without_importing_torch():
    """`make down` and `make status` stay quick: the launcher's imports leave torch out (a
    resume loads the checkpoint, and torch, only when it is asked for)."""
    probe = ("import sys, services.launcher.__main__, common.run.rundir; "
             "sys.exit(1 if 'torch' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", probe], timeout=60).returncode == 0
