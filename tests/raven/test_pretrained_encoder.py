"""Diffusion Policy with a pretrained encoder (the paper's DiffPo (Pre), issue 14 item 6): ImageNet weights cannot
be fetched here, so a torchvision-format ResNet-18 state dict saved to a file stands in for them. It goes through
``model.pretrained_backbone`` exactly as the real file would (train.py override -> build_model -> every camera's
backbone), and the trained checkpoint carries the weights, so loading it needs no weights file."""

from __future__ import annotations

import copy

import torch

from raven.checkpoint import load_model, save_model
from raven.config import apply_overrides, preset
from raven.policies import build_model
from test_backbone import torchvision_resnet18_state_dict


def test_diffpo_loads_a_torchvision_state_dict_and_its_checkpoint_needs_no_file(tmp_path):
    weights = tmp_path / "resnet18-f37072fd.pth"  # the name torchvision gives the ImageNet file
    sd = torchvision_resnet18_state_dict(seed=5)
    torch.save(sd, weights)

    cfg = preset("paper", policy="diffpo")  # ResNet-18 widths and blocks, as the ImageNet weights have
    cfg.model.cameras, cfg.model.camera_models = ("agentview", "robot0_eye_in_hand"), ("pinhole", "pinhole")
    cfg.model.robots, cfg.model.gripper_dims = ("robot0",), (2,)
    apply_overrides(cfg, [f"model.pretrained_backbone={weights}", "--diffpo.down_dims", "16,32,64",
                          "--diffpo.diffusion_step_embed_dim", "16"])
    torch.manual_seed(0)
    model = build_model(cfg)
    assert len(model.backbones) == 2
    for backbone in model.backbones:  # every camera's ResNet starts from the file's weights
        own = backbone.state_dict()
        for key in ("conv1.weight", "layer3.0.downsample.0.weight", "layer4.1.bn2.weight", "bn1.bias"):
            torch.testing.assert_close(own[key], sd[key])
    scratch_cfg = copy.deepcopy(cfg)
    scratch_cfg.model.pretrained_backbone = None
    scratch = build_model(scratch_cfg)
    assert not torch.allclose(scratch.backbones[0].state_dict()["conv1.weight"], sd["conv1.weight"])

    # a "trained" checkpoint: the weights are in model.safetensors, the file is no longer needed
    with torch.no_grad():
        model.backbones[0].conv1.weight.add_(0.25)
    ckpt = tmp_path / "ckpt"
    save_model(ckpt, model.state_dict(), cfg)
    weights.unlink()
    loaded, config = load_model(ckpt)
    assert config.model.pretrained_backbone is None
    torch.testing.assert_close(loaded.backbones[0].conv1.weight, model.backbones[0].conv1.weight)
