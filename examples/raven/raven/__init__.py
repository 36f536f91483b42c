"""RAVEN: an SE(3)-equivariant visuomotor policy from RGB cameras, built on geotok.

The reference application of geotok. Read it top to bottom:

- :mod:`raven.data`      the multi-camera episode format and the sequence sampler
- :mod:`raven.backbone`  ResNet-18 (GroupNorm, no max-pool) feature maps
- :mod:`raven.encoder`   cameras + end effectors -> geometric tokens -> geometric transformer
- :mod:`raven.decoder`   relative action decoder (action tokens at the end-effector pose)
- :mod:`raven.flow`      flow matching (noise at t = 0, data at t = 1)
- :mod:`raven.policy`    the policy API: reset / predict_action_chunk / select_action
- :mod:`raven.sim`       robosuite environments, scripted experts, robomimic import
- :mod:`raven.real`      UR5 + calibrated cameras: deployment and recording
"""
