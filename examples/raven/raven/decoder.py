"""The relative action decoder (section 4.2): the flow-matching velocity field.

For every arm ``a`` and action step ``k`` there is one *action token*:

- its **pose** is arm ``a``'s current end-effector pose ``P_t`` (all ``Ta`` tokens of an arm share it);
- its **features** are canonical, made from the noisy relative action ``x_t[a, k]`` (10 numbers,
  already in ``P_t``'s frame), the flow time ``t`` (a :class:`geotok.nn.SinusoidalTimeEmbedding`
  with scale 20, then an MLP), a learned per-step embedding and a learned per-arm embedding.

The tokens are ordered time-major (``k * A + a``) and pass through a
:class:`geotok.nn.GeometricTransformerDecoder`: block-causal self-attention among the action tokens
(``self_attention="block-causal"``, the default: token ``k * A + a`` sees every arm's steps ``<= k``,
so the decoder commutes with a permutation of the arms; with one arm simply the steps ``<= k``),
cross-attention to the encoder's scene tokens, feed-forward. ``"causal"`` is the plain token-causal
mask (arm ``a`` sees the arms before it at step ``k`` but not those after it: the decoder of
checkpoints written before the block-causal mask), ``"full"`` lets every token see every token.
A final linear map of each token's canonical features gives the velocity (10 numbers per arm
and step), expressed in ``P_t``'s frame like the actions themselves. Because the inputs are
relative (invariant) and the tokens are posed at ``P_t``, the velocity is invariant under a
global motion of the scene and the robot.

Sampling evaluates the velocity ``K = 10`` times for one observation. What does not change over
those steps is prepared once by :meth:`RelativeActionDecoder.prepare`: the action tokens' poses
and every block's cross-attention keys and values of the scene tokens
(:meth:`geotok.nn.GeometricTransformerDecoder.prepare_memory`: projected, moved to the world frame
and folded once instead of ten times). :meth:`RelativeActionDecoder.velocity` then runs one step.
"""

from __future__ import annotations

from dataclasses import dataclass
import torch
from torch import Tensor, nn

from geotok import FeatureType, GeometricTokens
from geotok.groups import SE3
from geotok.nn import BlockConfig, DecoderMemoryCache, GeometricTransformerDecoder, SinusoidalTimeEmbedding

from raven.actions import ACTION_DIM

__all__ = ["RelativeActionDecoder", "DecoderContext", "SELF_ATTENTION_MASKS"]

SELF_ATTENTION_MASKS = ("block-causal", "causal", "full")


@dataclass
class DecoderContext:
    """What the velocity field needs besides ``x_t`` and ``t``, prepared once per observation.

    Fields:

    - ``poses``: ``SE3 (B, Ta * A)``, the action tokens' poses (time-major, each arm's end effector);
    - ``scene``: the encoder's tokens ``(B, N)``;
    - ``memory``: every decoder block's cross-attention keys/values of ``scene``, a
      :class:`geotok.nn.DecoderMemoryCache` from
      :meth:`geotok.nn.GeometricTransformerDecoder.prepare_memory`, or
      ``None`` to attend to ``scene`` directly (training, where the weights change every step).
    """

    poses: SE3
    scene: GeometricTokens
    memory: DecoderMemoryCache | None = None

    def index_batch(self, index: torch.Tensor) -> "DecoderContext":
        """The context of the batch elements ``index`` (1-D, repeats allowed): several noisy action
        trajectories per observation share its scene keys, projected once (training with
        ``flow.samples_per_observation > 1``)."""
        memory = None if self.memory is None else self.memory.index_batch(index)
        return DecoderContext(self.poses[index], self.scene[index], memory)


class RelativeActionDecoder(nn.Module):
    """Velocity field ``v(x_t, t | scene tokens)`` for the relative action trajectories of all arms.

    Args:
        feature_type: token feature type (the encoder's).
        num_arms: ``A``.
        horizon: ``Ta`` (16).
        num_blocks: decoder blocks (4 in the paper).
        block: the :class:`geotok.nn.BlockConfig` of every block (RAVEN's:
            :meth:`raven.config.ModelConfig.block_config`).
        time_embedding_dim: width of the sinusoidal embedding.
        time_embedding_scale: ``t`` is multiplied by this before the embedding (20).
        self_attention: ``"block-causal"`` (default), ``"causal"`` or ``"full"``, see the module notes.
    """

    def __init__(
        self,
        feature_type: FeatureType | str,
        *,
        num_arms: int,
        horizon: int = 16,
        num_blocks: int = 4,
        block: BlockConfig,
        time_embedding_dim: int = 64,
        time_embedding_scale: float = 20.0,
        self_attention: str = "block-causal",
    ) -> None:
        super().__init__()
        if self_attention not in SELF_ATTENTION_MASKS:
            raise ValueError(f"self_attention: expected one of {SELF_ATTENTION_MASKS}, got {self_attention!r}")
        self.self_attention = self_attention
        self.feature_type = FeatureType.parse(feature_type) if isinstance(feature_type, str) else feature_type
        if num_arms < 1 or horizon < 1:
            raise ValueError(f"num_arms, horizon: expected positive integers, got {num_arms}, {horizon}")
        self.num_arms, self.horizon = int(num_arms), int(horizon)
        dim, scalars = self.feature_type.dim, self.feature_type.scalars
        self.time_embedding = SinusoidalTimeEmbedding(time_embedding_dim, scale=time_embedding_scale)
        hidden = max(dim, 2 * time_embedding_dim)
        self.time_mlp = nn.Sequential(nn.Linear(time_embedding_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden))
        self.action_in = nn.Linear(ACTION_DIM, hidden)
        self.input_mlp = nn.Sequential(nn.GELU(), nn.Linear(hidden, dim))
        self.step_embedding = nn.Parameter(0.02 * torch.randn(self.horizon, scalars))
        self.arm_embedding = nn.Parameter(0.02 * torch.randn(self.num_arms, scalars))
        self.transformer = GeometricTransformerDecoder(self.feature_type, num_blocks, config=block, causal=True)
        self.head = nn.Linear(dim, ACTION_DIM)

    def token_poses(self, eef_pose: SE3, batch: int) -> SE3:
        """``SE3 (B, Ta * A)``: arm ``a``'s end-effector pose for the tokens ``k * A + a`` (time-major)."""
        if not isinstance(eef_pose, SE3) or tuple(eef_pose.shape) != (batch, self.num_arms):
            shape = tuple(eef_pose.shape) if isinstance(eef_pose, SE3) else type(eef_pose).__name__
            raise ValueError(f"eef_pose: expected an SE3 of shape ({batch}, {self.num_arms}), got {shape}")
        expanded = eef_pose.unsqueeze(1).expand(batch, self.horizon, self.num_arms)
        return expanded.reshape(batch, self.horizon * self.num_arms)

    def action_tokens(
        self, x_t: Tensor, t: Tensor, eef_pose: SE3 | None = None, *, poses: SE3 | None = None
    ) -> GeometricTokens:
        """The ``A * Ta`` action tokens, time-major, posed at each arm's end effector.

        Args:
            x_t: ``(B, A, Ta, 10)`` noisy normalized relative actions.
            t: ``(B,)`` flow time in ``[0, 1]``.
            eef_pose: ``SE3 (B, A)`` current end-effector poses (or give ``poses``).
            poses: the tokens' poses from :meth:`token_poses`, ``SE3 (B, Ta * A)``.
        """
        expected = f"(B, {self.num_arms}, {self.horizon}, {ACTION_DIM})"
        if x_t.ndim != 4 or tuple(x_t.shape[1:]) != (self.num_arms, self.horizon, ACTION_DIM):
            raise ValueError(f"x_t: expected {expected}, got {tuple(x_t.shape)}")
        B, A, Ta, _ = x_t.shape
        if t.shape != (B,):
            raise ValueError(f"t: expected shape ({B},), got {tuple(t.shape)}")
        if poses is None:
            if eef_pose is None:
                raise ValueError("eef_pose: required when poses is not given")
            poses = self.token_poses(eef_pose, B)
        time = self.time_mlp(self.time_embedding(t))  # (B, hidden)
        h = self.action_in(x_t) + time[:, None, None, :]
        f = self.input_mlp(h)  # (B, A, Ta, C)
        s = self.feature_type.scalars
        scal = f[..., :s] + self.step_embedding[None, None] + self.arm_embedding[None, :, None]
        f = torch.cat([scal, f[..., s:]], -1)
        f = f.transpose(1, 2).reshape(B, Ta * A, -1)  # time-major
        return GeometricTokens(f, poses, self.feature_type)

    def prepare(self, eef_pose: SE3, scene: GeometricTokens, *, cache_memory: bool = True) -> DecoderContext:
        """Everything that stays fixed over the flow steps of one observation.

        Args:
            eef_pose: ``SE3 (B, A)`` current end-effector poses.
            scene: the encoder's tokens ``(B, N)``.
            cache_memory: precompute every block's cross-attention keys/values of ``scene``
                (for sampling; the cache refuses to be used once the weights change).
        """
        if not isinstance(scene, GeometricTokens):
            raise TypeError(f"scene: expected GeometricTokens, got {type(scene).__name__}")
        poses = self.token_poses(eef_pose, scene.batch_shape[0] if len(scene.batch_shape) else 1)
        memory = self.transformer.prepare_memory(scene) if cache_memory else None
        return DecoderContext(poses, scene, memory)

    def _decode(self, tokens: GeometricTokens, context: DecoderContext) -> GeometricTokens:
        memory = context.scene if context.memory is None else context.memory
        if self.self_attention == "full":
            return self.transformer(tokens, memory, causal=False)
        block = self.num_arms if self.self_attention == "block-causal" else 1
        return self.transformer(tokens, memory, causal=True, causal_block=block)

    def velocity(self, x_t: Tensor, t: Tensor, context: DecoderContext) -> Tensor:
        """Velocity ``(B, A, Ta, 10)`` for a prepared :class:`DecoderContext` (one flow step)."""
        tokens = self._decode(self.action_tokens(x_t, t, poses=context.poses), context)
        v = self.head(tokens.features)  # (B, Ta*A, 10)
        return v.reshape(x_t.shape[0], self.horizon, self.num_arms, ACTION_DIM).transpose(1, 2)

    def forward(self, x_t: Tensor, t: Tensor, eef_pose: SE3, scene: GeometricTokens) -> Tensor:
        """Velocity ``(B, A, Ta, 10)`` (normalized action units, end-effector frames); no caching."""
        return self.velocity(x_t, t, self.prepare(eef_pose, scene, cache_memory=False))
