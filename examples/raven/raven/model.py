"""RavenModel: encoder + relative action decoder + flow matching, with the normalizer.

Training (:meth:`RavenModel.compute_loss`, also ``forward``):

1. the absolute targets of the batch become end-effector-relative actions (:mod:`raven.actions`),
   normalized (:mod:`raven.normalize`): ``x1 (B, A, Ta, 10)``;
2. the encoder turns the observation history into scene tokens;
3. flow matching draws ``t ~ U[0, 1]`` and noise ``x0``, forms ``x_t = (1 - t) x0 + t x1`` and
   regresses the decoder's velocity onto ``x1 - x0`` with weights 10 (translation), 10 (rotation),
   1 (gripper); with ``flow.samples_per_observation = k > 1`` it draws ``k`` pairs ``(x0, t)`` per
   sample and the decoder runs on all of them against the one encoding (the encoder, which costs
   most, runs once: the decoder's gradient gets ``k`` times the samples for a fraction of the step).

Inference (:meth:`RavenModel.sample`): encode once, integrate the velocity field from noise in
10 exponential steps, unnormalize: relative actions ``(B, A, Ta, 10)``;
:meth:`RavenModel.predict_absolute` maps them to absolute world-frame targets with the current
end-effector poses.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np
import torch
from torch import Tensor, nn

from geotok.groups import SE3

from raven.actions import ACTION_DIM, absolute_to_relative, check_targets, relative_to_absolute
from raven.backbone import build_backbone
from raven.config import Config
from raven.decoder import RelativeActionDecoder
from raven.encoder import RavenEncoder
from raven.flow import FlowMatching, action_loss_weights, weighted_action_loss
from raven.normalize import Normalizer
from raven.observation import Observation, pose_from_pos_quat_wxyz, unit_quat_wxyz

__all__ = ["RavenModel", "fit_normalizer"]


class RavenModel(nn.Module):
    """The RAVEN policy network.

    Args:
        config: a :class:`~raven.config.Config` whose ``model`` section describes the data
            (``cameras``, ``camera_models``, ``robots``, ``gripper_dims``).
    """

    def __init__(self, config: Config) -> None:
        super().__init__()
        mc, fc = config.model, config.flow
        if not mc.cameras or not mc.robots:
            raise ValueError("config: model.cameras and model.robots must be set (train.py fills them from the dataset)")
        if not 1 <= mc.n_action_steps <= mc.horizon:
            raise ValueError(f"config: model.n_action_steps must be in [1, horizon={mc.horizon}], got {mc.n_action_steps}")
        k = fc.samples_per_observation
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"config: flow.samples_per_observation must be a positive integer, got {k!r}")
        self.config = config
        self.robots = list(mc.robots)
        self.normalizer = Normalizer(mc.gripper_dims)
        backbone = build_backbone(mc.backbone_widths, mc.backbone_blocks, mc.pretrained_backbone, mc.backbone_strides)
        block = mc.block_config()  # one transformer-block configuration for the encoder and the decoder
        self.encoder = RavenEncoder(
            cameras=mc.cameras,
            camera_models=mc.camera_models,
            robots=mc.robots,
            gripper_dims=mc.gripper_dims,
            feature_type=mc.feature_type,
            backbone=backbone,
            n_obs_steps=mc.n_obs_steps,
            num_blocks=mc.encoder_blocks,
            block=block,
        )
        self.decoder = RelativeActionDecoder(
            mc.feature_type,
            num_arms=len(mc.robots),
            horizon=mc.horizon,
            num_blocks=mc.decoder_blocks,
            block=block,
            time_embedding_dim=mc.time_embedding_dim,
            time_embedding_scale=mc.time_embedding_scale,
            self_attention=mc.decoder_self_attention,
        )
        self.flow = FlowMatching(fc.num_steps, fc.schedule, fc.exp_scale, fc.noise_scale, fc.sample_noise_scale)
        weights = action_loss_weights(fc.translation_weight, fc.rotation_weight, fc.gripper_weight)
        self.register_buffer("loss_weights", weights, persistent=False)
        self._compiled_sampler: Callable[[Observation, Tensor], tuple[Tensor, SE3]] | None = None

    @property
    def dtype(self) -> torch.dtype:
        return self.decoder.head.weight.dtype

    # -- pieces ------------------------------------------------------------------------------------
    def prepare_observation(self, obs: Mapping[str, Any] | Observation) -> Observation:
        """The observation dict validated once and typed (:mod:`raven.observation`), geometry in the model's dtype;
        an :class:`~raven.observation.Observation` passes through. Run it on the host before moving a batch to the
        device: the methods below take its result without any host-device synchronisation."""
        return self.encoder.processor(obs, dtype=self.dtype)

    def current_eef_pose(self, obs: Mapping[str, Any] | Observation) -> SE3:
        """``SE3 (B, A)``: every arm's end-effector pose at the last observation step ``t``."""
        return self.prepare_observation(obs).eef_poses(self.robots)[:, -1]

    def encode(self, obs: Mapping[str, Any] | Observation):
        """Observation history -> scene tokens (:class:`~geotok.GeometricTokens` ``(B, N)``)."""
        obs = self.prepare_observation(obs)
        states = [self.normalizer.normalize_gripper_state(a, obs.arms[r].gripper) for a, r in enumerate(self.robots)]
        return self.encoder(obs, states)

    def relative_actions(
        self, obs: Mapping[str, Any] | Observation, action: Mapping[str, Any], *, validate: bool = True
    ) -> Tensor:
        """Absolute targets of a batch -> relative actions ``(B, A, Ta, 10)`` (not normalized); ``validate=False``
        for targets checked where they entered (:meth:`prepare_batch`)."""
        pose = self.current_eef_pose(obs)
        rel = []
        for a, r in enumerate(self.robots):
            act = action[r]
            q = unit_quat_wxyz(act["target_quat_wxyz"].to(self.dtype))
            rel.append(absolute_to_relative(pose[:, a], act["target_pos"].to(self.dtype), q,
                                            act["gripper"].to(self.dtype), validate=validate))
        return torch.stack(rel, 1)

    def prepare_batch(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        """A training batch checked once and typed, where it enters (on the host, before the device copy): the
        observation through :meth:`prepare_observation`, every arm's targets checked (finite positions, unit
        quaternions after renormalization). :meth:`compute_loss` trusts a batch whose ``"obs"`` is an
        :class:`~raven.observation.Observation` and then reads no tensor value back on the host."""
        for r in self.robots:
            act = batch["action"][r]
            check_targets(act["target_pos"].to(self.dtype), unit_quat_wxyz(act["target_quat_wxyz"].to(self.dtype)),
                          f"action[{r!r}]")
        return {**batch, "obs": self.prepare_observation(batch["obs"])}

    # -- training ----------------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Flow-matching loss of a batch (the "Training samples" dict with a batch dimension).

        Returns:
            ``{"loss", "loss_translation", "loss_rotation", "loss_gripper"}`` (scalars); ``loss`` is
            the weighted sum that is optimised.
        """
        prepared = isinstance(batch["obs"], Observation)  # by prepare_batch: observation and targets checked
        obs = self.prepare_observation(batch["obs"])  # validated once; typed values below
        x1 = self.normalizer.normalize_actions(self.relative_actions(obs, batch["action"], validate=not prepared))
        scene = self.encode(obs)
        pose = self.current_eef_pose(obs)
        k = self.config.flow.samples_per_observation
        # k (noise, time) draws per observation: the encoder and the scene's cross-attention keys and
        # values are computed once for all of them
        context = self.decoder.prepare(pose, scene, cache_memory=k > 1)
        index = None  # the observation of every row of x1 (None: row b is observation b)
        if k > 1:
            index = torch.arange(x1.shape[0], device=x1.device).repeat_interleave(k)
            x1, context = x1[index], context.index_batch(index)
        x_t, t, target = self.flow.training_pair(x1, generator=generator)
        velocity = self.decoder.velocity(x_t, t, context)
        err = (velocity - target) ** 2  # (B k, A, Ta, 10)
        keep = None  # every step counts
        if self.config.flow.mask_padded_actions and "action_is_pad" in batch:
            pad = batch["action_is_pad"]
            keep = ~(pad if index is None else pad[index])  # the rows of x1 and of the context: one index
        return weighted_action_loss(err, self.loss_weights, keep)

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """Same as :meth:`compute_loss` (so DistributedDataParallel sees a forward call)."""
        return self.compute_loss(batch)

    # -- inference ---------------------------------------------------------------------------------
    def noise_shape(self, batch_size: int) -> tuple[int, int, int, int]:
        return (batch_size, len(self.robots), self.config.model.horizon, ACTION_DIM)

    @torch.no_grad()  # not inference_mode: torch.compile cannot trace input views under it
    def sample(
        self,
        obs: Mapping[str, Any] | Observation,
        noise: Tensor | None = None,
        generator: torch.Generator | None = None,
        *,
        cache_memory: bool = True,
    ) -> Tensor:
        """Relative action trajectories ``(B, A, Ta, 10)`` (metres, 6D rotation, gripper) for a batch.

        The observation is encoded once; the decoder's cross-attention keys/values of the scene
        tokens are computed once too (``cache_memory``) and reused by the ``K`` flow steps.

        Args:
            obs: observation history batch: an :class:`~raven.observation.Observation` (from
                :meth:`prepare_observation`: then sampling performs no host-device synchronisation) or the
                dict (``rgb (B, To, 3, h, w)``, ...), validated first.
            noise: optional fixed ``x0`` of shape ``(B, A, Ta, 10)`` (then sampling is deterministic).
            generator: for the noise when ``noise`` is not given.
            cache_memory: reuse the scene's keys/values over the flow steps (same result, faster).
        """
        return self._sample(self.prepare_observation(obs), noise, generator, cache_memory)[0]

    def compile_inference(self, **options: Any) -> None:
        """Compile the inference path (encoder, the ``K`` flow steps of the decoder, unnormalization) with
        :func:`torch.compile`; :meth:`sample` and :meth:`predict_absolute` then run the compiled graph.

        On a CPU the decoder's many small operations dominate a chunk, and inductor fuses them (measured in
        ``benchmarks/raven_speed.py --compile``). The first call compiles (minutes on a small CPU; inductor's
        on-disk cache makes later processes faster); a new batch size or image size compiles again. The start
        noise is drawn eagerly (:meth:`raven.flow.FlowMatching.draw_noise`, the same numbers as the eager path
        for the same generator), so results equal eager ones to float round-off.

        Args:
            options: passed to :func:`torch.compile` (e.g. ``backend``, ``mode``, ``dynamic``).
        """
        self._compiled_sampler = torch.compile(self._sample_from_noise, **options)

    @property
    def inference_compiled(self) -> bool:
        """Whether :meth:`compile_inference` was called."""
        return self._compiled_sampler is not None

    def _sample(
        self, obs: Observation, noise: Tensor | None, generator: torch.Generator | None, cache_memory: bool = True
    ) -> tuple[Tensor, SE3]:
        """:meth:`sample` of a typed observation, and the current end-effector poses ``SE3 (B, A)`` it used."""
        if self._compiled_sampler is None or not cache_memory:
            return self._sample_from_noise(obs, noise, generator, cache_memory)
        if noise is None:  # drawn outside the graph, as the eager path draws it
            where = obs.arms[self.robots[0]].gripper
            noise = self.flow.draw_noise(self.noise_shape(obs.batch_shape[0]), generator=generator,
                                         dtype=self.dtype, device=where.device)
        return self._compiled_sampler(obs, noise)

    def _sample_from_noise(
        self, obs: Observation, noise: Tensor | None, generator: torch.Generator | None = None, cache_memory: bool = True
    ) -> tuple[Tensor, SE3]:
        scene = self.encode(obs)
        pose = self.current_eef_pose(obs)
        B = pose.shape[0]
        if noise is not None:
            noise = noise.to(device=pose.translation.device, dtype=self.dtype)
        context = self.decoder.prepare(pose, scene, cache_memory=cache_memory)
        x1 = self.flow.sample(
            lambda x, t: self.decoder.velocity(x, t, context),
            self.noise_shape(B),
            noise=noise,
            dtype=self.dtype,
            device=pose.translation.device,
            generator=generator,
        )
        return self.normalizer.unnormalize_actions(x1), pose

    @torch.no_grad()  # not inference_mode: torch.compile cannot trace input views under it
    def predict_absolute(
        self, obs: Mapping[str, Any] | Observation, noise: Tensor | None = None, generator: torch.Generator | None = None
    ) -> dict[str, dict[str, Tensor]]:
        """Absolute world-frame targets per arm: ``{arm: {"target_pos" (B, Ta, 3), "target_quat_wxyz"
        (B, Ta, 4), "gripper" (B, Ta, 1)}}``."""
        rel, pose = self._sample(self.prepare_observation(obs), noise, generator)  # the pose is computed once
        out = {}
        for a, r in enumerate(self.robots):
            pos, quat, grip = relative_to_absolute(pose[:, a], rel[:, a])
            out[r] = {"target_pos": pos, "target_quat_wxyz": quat, "gripper": grip}
        return out


@torch.no_grad()
def fit_normalizer(model: RavenModel, dataset: Any, *, max_samples: int = 4096, seed: int = 0) -> None:
    """Fit ``model.normalizer`` from a :class:`raven.data.SequenceDataset`'s low-dim streams.

    Relative actions are formed exactly as in training (targets ``t .. t + Ta - 1`` relative to the
    pose at ``t``, repeated at the episode end) for up to ``max_samples`` random ``t``; the gripper
    state statistics use every step.
    """
    low = dataset.low_dim_arrays()
    lengths = np.asarray(dataset.episode_lengths, dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    starts = np.concatenate([np.arange(T) + o for T, o in zip(lengths, offsets)])
    ends = np.concatenate([np.full(T, o + T - 1) for T, o in zip(lengths, offsets)])
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(starts), size=min(max_samples, len(starts)), replace=False) if max_samples > 0 else np.arange(len(starts))
    t, last = starts[pick], ends[pick]
    Ta = model.config.model.horizon
    idx = np.minimum(t[:, None] + np.arange(Ta)[None], last[:, None])  # (S, Ta)
    rel, grip = [], []
    dtype = torch.float64
    for r in model.robots:
        rob, act = low["robots"][r], low["actions"][r]
        pose = pose_from_pos_quat_wxyz(torch.as_tensor(rob["eef_pos"][t], dtype=dtype),
                                       torch.as_tensor(rob["eef_quat_wxyz"][t], dtype=dtype))
        rel.append(
            absolute_to_relative(
                pose,
                torch.as_tensor(act["target_pos"][idx], dtype=dtype),
                unit_quat_wxyz(torch.as_tensor(act["target_quat_wxyz"][idx], dtype=dtype)),
                torch.as_tensor(act["gripper"][idx], dtype=dtype),
            ).reshape(-1, ACTION_DIM)
        )
        grip.append(torch.as_tensor(rob["gripper"], dtype=dtype))
    model.normalizer.fit(rel, grip)
