"""The policy registry, per-policy config sections, generated --help, and checkpoints across policies."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from dataclasses import dataclass, fields
from pathlib import Path

import pytest
import torch
from example_scripts import load_script
from tiny_models import one_camera_bc_config

from raven.checkpoint import MODEL_FILE, check_checkpoint_policy, checkpoint_policy, load_model, save_model
from raven.config import Config, apply_overrides, parse_overrides, preset
from raven.model import RavenModel
from raven.policies import available_policies, build_model, get_policy, register_policy
from raven.policies.help import config_help

ROOT = Path(__file__).resolve().parents[2]
MINE = ("raven", "diffpo", "bc")  # the packages of issue 14 part 1; each field has a doc line


def tiny_raven_config() -> Config:
    cfg = preset("cpu-small")
    m = cfg.model
    m.backbone_widths, m.feature_type, m.num_heads = (8, 8, 16, 16), "8s+4v+4p", 2
    m.time_embedding_dim, m.crop_size = 16, 36
    m.cameras, m.camera_models, m.robots, m.gripper_dims = ("front",), ("pinhole",), ("robot0",), (2,)
    return cfg


def test_registry_lookup_and_errors():
    names = available_policies()
    assert {"raven", "diffpo", "bc"} <= set(names)
    assert get_policy("raven").model_cls is RavenModel and get_policy("raven").section == "flow"
    with pytest.raises(ValueError, match=r"unknown policy 'nope'; known policies: .*bc.*diffpo.*raven"):
        get_policy("nope")
    with pytest.raises(ValueError, match="name: expected a lower-case policy name"):
        register_policy("Bad Name", type("C", (), {}), RavenModel)

    @dataclass
    class Other:
        x: int = 1  # a field

    with pytest.raises(TypeError, match="config_cls: expected a dataclass"):
        register_policy("other", int, RavenModel)
    with pytest.raises(ValueError, match="already registered"):
        register_policy("raven", Other, RavenModel)
    with pytest.raises(ValueError, match=r"inference_fields: \['y'\] are not fields of Other"):
        register_policy("other", Other, RavenModel, inference_fields=("x", "y"))


def test_each_policy_names_its_own_loss():
    """loss.png's axis is the registered policy's loss: the diffusion baselines' is not a flow-matching loss."""
    for name in ("diffpo", "equidiffpo"):
        assert "denoising" in get_policy(name).loss_name
    assert get_policy("raven").loss_name == get_policy("raven-abs").loss_name == "flow-matching loss"
    assert "L1" in get_policy("act").loss_name and "L2" in get_policy("bc").loss_name


def test_config_sections_per_policy_round_trip():
    cfg = preset("cpu-small", policy="bc")
    data = cfg.to_dict()
    assert data["policy"] == "bc" and "bc" in data
    back = Config.from_json(cfg.to_json())
    assert back.policy == "bc" and back.bc == cfg.bc and back.train == cfg.train
    # a RAVEN config saves exactly today's sections (so today's files and tomorrow's agree)
    assert set(preset("cpu-small").to_dict()) == {"preset", "policy", "model", "flow", "data", "train", "diffpo"}
    with pytest.raises(ValueError, match="unknown config section 'nonsense'"):
        Config.from_dict({**data, "nonsense": {}})
    with pytest.raises(AttributeError):
        cfg.nonsense  # noqa: B018


def test_overrides_reach_policy_sections_in_every_spelling():
    cfg = preset("cpu-small", policy="bc")
    apply_overrides(cfg, ["bc.mlp_hidden=32", "--bc.cnn_widths", "8", "8", "16", "16", "--bc.shift-pad", "2",
                          "--model.backbone_widths", "8,8,16,16", "--train.ema", "True", "train.lr=3e-4"])
    assert (cfg.bc.mlp_hidden, cfg.bc.cnn_widths, cfg.bc.shift_pad) == (32, (8, 8, 16, 16), 2)
    assert cfg.model.backbone_widths == (8, 8, 16, 16) and cfg.train.ema is True and cfg.train.lr == 3e-4
    with pytest.raises(ValueError, match="unknown field 'bc.nope'"):
        apply_overrides(cfg, ["bc.nope=1"])
    with pytest.raises(ValueError, match="bc.mlp_hidden: expected an integer"):
        apply_overrides(cfg, ["bc.mlp_hidden=wide"])
    assert parse_overrides(["--train.lr", "-1e-3", "x.y=2"]) == [("train.lr", "-1e-3"), ("x.y", "2")]


@pytest.mark.parametrize("policy", MINE)
def test_help_lists_every_field_with_default_and_doc(policy):
    spec = get_policy(policy)
    cfg = preset("cpu-small", policy=policy)
    text = config_help(policy, "cpu-small")
    entries = {m.group(1): m.group(2) for m in re.finditer(r"^  --(\w+\.\w+)(.*?)(?=^  --|^\s*$|\Z)", text, re.S | re.M)}
    for section in spec.sections:
        for f in fields(cfg.section(section)):
            key = f"{section}.{f.name}"
            assert key in entries, f"{key} missing from --help"
            body = " ".join(entries[key].split())
            assert "(default:" in body, key
            words = body.split("(default:")[0].split()
            while words and (re.fullmatch(r"[\[\]{}A-Z|.,]+", words[0]) or re.fullmatch(r"\{[^}]*\}\S*", words[0])):
                words.pop(0)  # the metavar: INT, [INT [INT ...]], {True,False}, {None}|STR
            assert words, f"{key} has no doc line"


def test_train_script_help_per_policy():
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "raven" / "train.py"), "--policy", "bc", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "--bc.cnn_widths" in out.stdout and "(default: 32 64 128 128)" in out.stdout
    assert "--flow.num_steps" not in out.stdout  # RAVEN's section is not bc's


def test_todays_checkpoints_still_load(tmp_path):
    """A checkpoint as written before the registry: config.json without a policy key, metadata without one."""
    from safetensors.torch import save_file

    cfg = tiny_raven_config()
    torch.manual_seed(0)
    model = RavenModel(cfg)
    data = cfg.to_dict()
    del data["policy"]
    (tmp_path / "config.json").write_text(json.dumps(data))
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(tmp_path / MODEL_FILE), metadata={"format": "raven"})
    loaded, config = load_model(tmp_path)
    assert isinstance(loaded, RavenModel) and config.policy == "raven"
    assert checkpoint_policy(tmp_path) == "raven"
    for k, v in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)


def test_checkpoints_record_their_policy(tmp_path):
    from safetensors import safe_open

    cfg = one_camera_bc_config()
    model = build_model(cfg)
    save_model(tmp_path, model.state_dict(), cfg)
    with safe_open(str(tmp_path / MODEL_FILE), "pt") as f:
        assert f.metadata()["policy"] == "bc"
    assert json.loads((tmp_path / "config.json").read_text())["policy"] == "bc"
    loaded, config = load_model(tmp_path)
    assert type(loaded) is type(model) and config.bc == cfg.bc
    check_checkpoint_policy(tmp_path, "bc")
    check_checkpoint_policy(tmp_path, None)
    with pytest.raises(ValueError, match="--policy: expected a checkpoint of 'raven', but .* holds one of 'bc'"):
        check_checkpoint_policy(tmp_path, "raven")


def test_eval_and_deploy_check_the_checkpoints_policy(tmp_path):
    cfg = one_camera_bc_config()
    save_model(tmp_path, build_model(cfg).state_dict(), cfg)
    settings, _ = load_script("eval").parse_args(["--checkpoint", str(tmp_path), "--policy", "bc"])
    assert settings.checkpoint == str(tmp_path)
    with pytest.raises(ValueError, match="expected a checkpoint of 'raven'"):
        load_script("eval").parse_args(["--checkpoint", str(tmp_path), "--policy", "raven"])
    with pytest.raises(ValueError, match="expected a checkpoint of 'diffpo'"):
        load_script("deploy").main(["--checkpoint", str(tmp_path), "--config",
                                str(ROOT / "examples" / "raven" / "configs" / "ur5_sim.yaml"), "--policy", "diffpo"])
