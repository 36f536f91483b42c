"""RAVEN: an SE(3)-equivariant visuomotor policy from RGB cameras, built on geotok.

The reference application of geotok. Read it top to bottom:

- :mod:`raven.data`        the multi-camera episode format and the sequence sampler
- :mod:`raven.config`      dataclass configs, the ``paper`` and ``cpu-small`` presets, overrides
- :mod:`raven.backbone`    ResNet-18 (GroupNorm, no max-pool) feature maps
- :mod:`raven.encoder`     cameras + end effectors -> geometric tokens -> geometric transformer
- :mod:`raven.actions`     absolute targets <-> end-effector-relative actions (translation, 6D rotation, gripper)
- :mod:`raven.normalize`   per-arm min-max statistics of translations and gripper values
- :mod:`raven.decoder`     relative action decoder (action tokens at the end-effector pose)
- :mod:`raven.flow`        flow matching (noise at t = 0, data at t = 1)
- :mod:`raven.model`       encoder + decoder + flow matching: the loss and the sampler
- :mod:`raven.policy`      the closed-loop policy API: reset / predict_action_chunk / select_action
- :mod:`raven.policies`    the policy registry and interface; one package per policy (``--policy raven``,
                           ``raven-abs``, ``diffpo``, ``equidiffpo``, ``act``, ``bc``)
- :mod:`raven.baseline`    the Diffusion Policy network (``--policy diffpo``)
- :mod:`raven.training`    the training loop: AdamW, warm-up + cosine, EMA, resume, DDP
- :mod:`raven.checkpoint`  safetensors + JSON checkpoints, written atomically; load_policy
- :mod:`raven.atomic`      atomic file writes (temp file, fsync, rename), used for every file written
- :mod:`raven.synthetic`   a small ray-cast "reach the cube" task for tests and smoke runs
- :mod:`raven.sim`         robosuite environments, scripted experts, robomimic import
- :mod:`raven.eval`        closed-loop evaluation (success rates, videos)
- :mod:`raven.real`        UR5 + calibrated cameras: deployment and recording
"""
