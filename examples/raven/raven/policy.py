"""The RAVEN policy API: ``reset()``, ``predict_action_chunk(obs)``, ``select_action(obs)``.

It takes one observation step at a time in the RAVEN data contract (numpy)::

    obs = {"cameras": {name: {"rgb": uint8[H, W, 3], "intrinsics": [3, 3], "extrinsics": [4, 4],
                              "model": ..., "distortion": [4] | None}},
           "robots": {arm: {"eef_pos": [3], "eef_quat_wxyz": [4], "gripper": [G]}}}

and returns absolute world-frame end-effector targets per arm::

    {arm: {"target_pos": float64[3], "target_quat_wxyz": float64[4], "gripper": float64[1]}}

Each frame is (optionally resized and) centre-cropped exactly like the validation data, with the
intrinsics updated (:func:`raven.data.transforms.center_crop_observation`). The last ``To = 2``
observations form the history (the first one is repeated after :meth:`RavenPolicy.reset`). A chunk
of ``Ta = 16`` relative actions is predicted, turned into absolute targets with the current
end-effector poses, and a new chunk is predicted every ``n_action_steps = 8`` calls.

What each call executes is the business of a :class:`raven.blending.ChunkBlender` (``model.chunk_blending``):
``"none"`` (the default, the paper's) executes the newest chunk's steps, so the first 8 of each chunk;
``"ensemble"`` is ACT's temporal ensembling, every chunk that covers the step weighted ``exp(-k i)`` (``k =
model.ensemble_decay``, ``i = 0`` the oldest), averaged on SE(3); with ``n_action_steps = 1`` that is ACT's closed
loop, a prediction per step. ``"crossfade"`` fades each new chunk in over its overlap with the previous one.
Every one of them is a weighted mean of poses computed in the world frame, so it keeps the policy's
equivariance: moving the world moves each executed target with it.

The history of a prediction is validated once, on the host, by the network's ``prepare_observation``
(RAVEN's: :class:`raven.observation.ObservationProcessor`, which builds the camera models and ``SE3``
poses); the typed result goes to the device, and the network's forward pass validates nothing again.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
import torch
from torch import Tensor

from raven.blending import ChunkBlender, TimedChunk
from raven.config import Config
from raven.data.transforms import center_crop_observation, resize_observation
from raven.model import RavenModel

if TYPE_CHECKING:
    from raven.policies import base

__all__ = ["RavenPolicy"]


class RavenPolicy:
    """Closed-loop wrapper around a trained policy network: :class:`~raven.model.RavenModel` or any other
    registered policy's (:class:`raven.policies.base.PolicyModel`: whatever has ``predict_absolute``).

    Args:
        model: the network (put in eval mode here).
        config: its configuration (crop, resize, history and chunk sizes).
        device: where to run it.
        n_action_steps: how many steps to execute before predicting again, 1 to ``Ta``
            (default ``config.model.n_action_steps``, 8).
        blending: how overlapping chunks make each step's action, one of :data:`raven.blending.BLENDINGS`
            (default ``config.model.chunk_blending``, ``"none"``).
        ensemble_decay: ``k`` of the ``"ensemble"`` weights ``exp(-k i)`` (default ``config.model.ensemble_decay``).
        generator: optional ``torch.Generator`` for the flow noise (reproducible rollouts).
    """

    def __init__(
        self,
        model: RavenModel | base.PolicyModel,
        config: Config,
        *,
        device: str | torch.device = "cpu",
        n_action_steps: int | None = None,
        blending: str | None = None,
        ensemble_decay: float | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        if not isinstance(model, torch.nn.Module) or not callable(getattr(model, "predict_absolute", None)):
            raise TypeError(f"model: expected a policy network with predict_absolute (raven.policies.base.PolicyModel), "
                            f"got {type(model).__name__}")
        self.model = model.to(device).eval()
        self.config = config
        self.device = torch.device(device)
        self.n_action_steps = int(n_action_steps or config.model.n_action_steps)
        if not 1 <= self.n_action_steps <= config.model.horizon:
            raise ValueError(f"n_action_steps: expected 1..{config.model.horizon}, got {self.n_action_steps}")
        self.blending = config.model.chunk_blending if blending is None else blending
        decay = config.model.ensemble_decay if ensemble_decay is None else ensemble_decay
        try:
            self._blender = ChunkBlender(self.blending, ensemble_decay=decay)
        except ValueError as exc:  # name the config field the value came from
            raise ValueError(f"model.chunk_blending / model.ensemble_decay: {exc}") from None
        self.generator = generator
        self._obs: deque[dict[str, Any]] = deque(maxlen=config.model.n_obs_steps)
        self._tick = 0  # control steps executed since reset()
        self._next_prediction = 0  # the tick of the next prediction
        #: the most recent predicted chunk (absolute targets per arm), e.g. for drawing it into a video
        self.last_chunk: dict[str, dict[str, np.ndarray]] | None = None

    # -- API ---------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the observation history and the predicted chunks (call at the start of an episode)."""
        self._obs.clear()
        self._blender.reset()
        self._tick = self._next_prediction = 0
        self.last_chunk = None

    def predict_action_chunk(self, obs: Mapping[str, Any], noise: Tensor | None = None) -> dict[str, dict[str, np.ndarray]]:
        """Add ``obs`` to the history and predict a whole chunk.

        Args:
            obs: one observation step (numpy, the RAVEN data contract).
            noise: optional fixed flow noise ``(1, A, Ta, 10)``.

        Returns:
            ``{arm: {"target_pos" (Ta, 3), "target_quat_wxyz" (Ta, 4), "gripper" (Ta, 1)}}``, float64.
        """
        self._push(obs)
        return self._predict(noise)

    def select_action(self, obs: Mapping[str, Any]) -> dict[str, dict[str, np.ndarray]]:
        """The next action to execute: ``{arm: {"target_pos" (3,), "target_quat_wxyz" (4,), "gripper" (1,)}}``.

        Predicts a new chunk at the first call and every ``n_action_steps`` calls after it; the action is the
        blending of the chunks that cover this step (the newest chunk's step with ``"none"``). An observation
        that no prediction will read (:meth:`needs_frames` was ``False``) may come without ``"rgb"`` frames.
        """
        self._push(obs, needed=self.needs_frames())
        if self._tick >= self._next_prediction:
            chunk = self._predict(None)
            self._blender.add(TimedChunk(chunk, start=self._tick, arrival=self._tick))
            self._next_prediction = self._tick + self.n_action_steps
        action = self._blender.action_at(self._tick)
        assert action is not None  # the newest chunk covers its n_action_steps <= Ta steps
        self._tick += 1
        return action

    def observe(self, obs: Mapping[str, Any]) -> None:
        """Add one observation step to the history without predicting (asynchronous deployment:
        :mod:`raven.real.async_inference` observes every tick and predicts from :meth:`history_batch`)."""
        self._push(obs)

    def predict_chunk(self, history: Mapping[str, Any], noise: Tensor | None = None) -> dict[str, dict[str, np.ndarray]]:
        """A whole chunk from a history batch taken earlier with :meth:`history_batch` (safe to run in another
        thread while :meth:`observe` adds newer steps). Returns absolute targets as :meth:`predict_action_chunk`."""
        return self._predict(noise, history)

    def needs_frames(self) -> bool:
        """Whether the observation of the next :meth:`select_action` call feeds a prediction.

        A chunk is predicted from the last ``To`` observations every ``n_action_steps`` steps, so with ``q``
        steps left before the next prediction the next observation is read iff ``q < To``. Otherwise it leaves
        the history before the next prediction, and the caller may skip rendering its frames (closed-loop
        evaluation does: ``To = 2`` of every ``n_action_steps = 8`` steps are rendered; every step with 1).
        """
        return self._next_prediction - self._tick < (self._obs.maxlen or 1)

    # -- internals ---------------------------------------------------------------------------------
    def preprocess(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        """One numpy step -> cropped, checked torch tensors (no batch or time axis; float64 geometry)."""
        if not isinstance(obs, Mapping) or "cameras" not in obs or "robots" not in obs:
            raise ValueError("obs: expected a dict with 'cameras' and 'robots' (the RAVEN data contract)")
        mc = self.config.model
        missing = [c for c in mc.cameras if c not in obs["cameras"]]
        if missing:
            raise ValueError(f"obs: cameras {missing} missing; the policy was trained with {list(mc.cameras)}")
        missing = [r for r in mc.robots if r not in obs["robots"]]
        if missing:
            raise ValueError(f"obs: robots {missing} missing; the policy was trained with {list(mc.robots)}")
        no_frames = [c for c in mc.cameras if "rgb" not in obs["cameras"][c]]
        if no_frames:
            raise ValueError(f"obs: cameras {no_frames} have no 'rgb' frame, and this observation feeds a prediction "
                             "(render it whenever needs_frames() is True)")
        obs = {"cameras": {c: obs["cameras"][c] for c in mc.cameras}, "robots": obs["robots"]}
        if self.config.data.resize:
            obs = resize_observation(obs, self.config.data.resize)
        obs = center_crop_observation(obs, mc.crop_size)
        # float64 here; the model casts to its own dtype (keeps large world coordinates exact)
        f64 = lambda x: torch.as_tensor(np.asarray(x, dtype=np.float64))  # noqa: E731
        cams = {}
        for c in mc.cameras:
            cam = obs["cameras"][c]
            rgb = np.asarray(cam["rgb"])
            if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[-1] != 3:
                raise ValueError(f"obs['cameras'][{c!r}]['rgb']: expected uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
            dist = cam.get("distortion")
            cams[c] = {
                "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))),
                "intrinsics": f64(cam["intrinsics"]),
                "extrinsics": f64(cam["extrinsics"]),
                "distortion": f64(np.zeros(4) if dist is None else dist),
            }
        robots = {r: {k: f64(obs["robots"][r][k]) for k in ("eef_pos", "eef_quat_wxyz", "gripper")} for r in mc.robots}
        return {"cameras": cams, "robots": robots}

    def _push(self, obs: Mapping[str, Any], needed: bool = True) -> None:
        if not needed and self._obs and any("rgb" not in cam for cam in obs.get("cameras", {}).values()):
            # no frames, and evicted from the history before the next prediction: keep a placeholder
            self._obs.append(None)
            return
        step = self.preprocess(obs)
        if not self._obs:
            for _ in range(self._obs.maxlen or 1):
                self._obs.append(step)
        else:
            self._obs.append(step)

    def history_batch(self) -> dict[str, Any]:
        """The current history as a batch of one: tensors ``(1, To, ...)`` on the policy's device."""
        return self._history(self.device)

    def _history(self, device: torch.device) -> dict[str, Any]:
        """The current history as a batch of one on ``device``."""
        if not self._obs:
            raise ValueError("obs: no observation yet; call predict_action_chunk or select_action with one")
        steps = list(self._obs)
        if any(s is None for s in steps):
            raise ValueError("obs: the history holds observations without 'rgb' frames (passed while needs_frames() "
                             "was False); a prediction needs the last To observations with frames")

        def stack(get):
            return torch.stack([get(s) for s in steps], 0).unsqueeze(0).to(device)

        mc = self.config.model
        return {
            "cameras": {c: {k: stack(lambda s, c=c, k=k: s["cameras"][c][k]) for k in steps[0]["cameras"][c]} for c in mc.cameras},
            "robots": {r: {k: stack(lambda s, r=r, k=k: s["robots"][r][k]) for k in steps[0]["robots"][r]} for r in mc.robots},
        }

    def _predict(self, noise: Tensor | None, history: Mapping[str, Any] | None = None) -> dict[str, dict[str, np.ndarray]]:
        # the boundary: the network's processor validates the history once and types it (raven.observation), on
        # the host for the policy's own history; the network's forward pass then trusts it (no synchronisation)
        batch = self._history(torch.device("cpu")) if history is None else history
        prepare = getattr(self.model, "prepare_observation", None)
        obs = prepare(batch) if prepare is not None else batch
        out = self.model.predict_absolute(_to_device(obs, self.device), noise=noise, generator=self.generator)
        result = {}
        for arm, fields in out.items():
            result[arm] = {k: v[0].detach().cpu().double().numpy() for k, v in fields.items()}
            result[arm]["gripper"] = np.clip(result[arm]["gripper"], -1.0, 1.0)
        self.last_chunk = result
        return result


def _to_device(obs: Any, device: torch.device) -> Any:
    """A typed observation or a nested dict of tensors on ``device``."""
    if isinstance(obs, Mapping):
        return {k: _to_device(v, device) for k, v in obs.items()}
    if isinstance(obs, Tensor):
        return obs.to(device)
    return obs.to(device)  # raven.observation.Observation
