"""Smooth transitions between overlapping action chunks: one action per control tick from timed chunks.

A chunk predicted from the observation of tick ``s`` holds the absolute targets for ticks ``s, s + 1, ...,
s + Ta - 1`` (its step ``k`` is tick ``s + k``). With asynchronous inference it arrives some ticks later, at tick
``a > s``, while the previous chunk still covers the next ticks; a :class:`ChunkBlender` decides which targets the
arm gets from then on (``mode``):

``"none"``
    the newest chunk that has arrived wins from its arrival tick (its first ``a - s`` steps, already in the past,
    are dropped). The targets can jump at the switch: two predictions of the same future differ.
``"ensemble"``
    ACT's temporal ensembling (Zhao et al. 2023): every chunk that covers the tick contributes, weighted
    ``exp(-decay * i)`` with ``i = 0`` for the oldest (ACT's ``k = 0.01``), averaged on SE(3) (:func:`mean_action`:
    positions and grippers linearly, rotations by their chordal mean, one SVD per arm and tick).
``"crossfade"``
    the new chunk's weight ramps linearly from ``1 / (L + 1)`` at its arrival to 1 after ``L`` ticks, ``L`` the
    overlap with the previous plan (at most ``crossfade_steps`` when set), blended with the previous plan by slerp.

Actions are the RAVEN action dicts (``DESIGN.md``): ``{arm: {"target_pos" (3,), "target_quat_wxyz" (4,),
"gripper" (1,)}}``; chunks hold the same fields with a leading step axis ``(T, ...)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

__all__ = ["BLENDINGS", "ChunkBlender", "TimedChunk", "blend_actions", "chunk_length", "mean_action"]

BLENDINGS = ("none", "ensemble", "crossfade")
FIELDS = ("target_pos", "target_quat_wxyz", "gripper")

Action = dict[str, dict[str, np.ndarray]]
Chunk = Mapping[str, Mapping[str, Any]]


def chunk_length(chunk: Chunk) -> int:
    """The number of steps ``T`` of a chunk; every field of every arm must have it.

    Raises:
        ValueError: a missing field or unequal lengths, naming the arm and field.
    """
    if not isinstance(chunk, Mapping) or not chunk:
        raise ValueError(f"chunk: expected a non-empty dict arm -> fields, got {type(chunk).__name__}")
    lengths = set()
    for arm, fields in chunk.items():
        for f in FIELDS:
            if f not in fields:
                raise ValueError(f"chunk[{arm!r}]: expected the field {f!r}, got {sorted(fields)}")
            lengths.add(int(np.shape(fields[f])[0]))
    if len(lengths) != 1:
        raise ValueError(f"chunk: expected every field to have the same number of steps, got {sorted(lengths)}")
    return lengths.pop()


def _step(chunk: Chunk, k: int) -> Action:
    return {arm: {f: np.asarray(v[f][k], np.float64) for f in FIELDS} for arm, v in chunk.items()}


def blend_actions(a: Action, b: Action, weight: float) -> Action:
    """``a`` moved towards ``b`` by ``weight`` in [0, 1]: positions and grippers linearly, rotations by slerp.

    ``weight = 0`` gives ``a``, ``1`` gives ``b`` (exactly, without a round trip through a rotation matrix).
    """
    if weight <= 0.0:
        return a
    if weight >= 1.0:
        return b
    import torch  # here, so that the robot.yaml schema (which names the blendings) imports without torch

    from geotok.groups import SE3

    out: Action = {}
    for arm in a:
        pa = SE3.from_pos_quat_wxyz(torch.as_tensor(a[arm]["target_pos"]), torch.as_tensor(a[arm]["target_quat_wxyz"]))
        pb = SE3.from_pos_quat_wxyz(torch.as_tensor(b[arm]["target_pos"]), torch.as_tensor(b[arm]["target_quat_wxyz"]))
        pos, quat = pa.interpolate(pb, float(weight)).to_pos_quat_wxyz()
        grip = (1.0 - weight) * a[arm]["gripper"] + weight * b[arm]["gripper"]
        out[arm] = {"target_pos": pos.numpy(), "target_quat_wxyz": quat.numpy(), "gripper": grip}
    return out


def mean_action(actions: list[Action], weights: Any) -> Action:
    """The weighted mean of actions on SE(3): positions and grippers linearly, rotations by their chordal mean
    (:func:`geotok.groups.so3.chordal_mean`, bi-invariant, so the mean moves with the world).

    Args:
        actions: ``K >= 1`` actions of the same arms.
        weights: ``K`` non-negative weights with a positive sum (normalised here).
    """
    w = np.asarray(weights, dtype=np.float64)
    if not actions or w.shape != (len(actions),):
        raise ValueError(f"weights: expected one weight per action ({len(actions)}), got shape {w.shape}")
    if len(actions) == 1:
        return actions[0]
    import torch  # here, so that the robot.yaml schema (which names the blendings) imports without torch

    from geotok.groups import chordal_mean, matrix_to_quat_wxyz, quat_wxyz_to_matrix

    w = w / w.sum()
    out: Action = {}
    for arm in actions[0]:
        quats = torch.as_tensor(np.stack([a[arm]["target_quat_wxyz"] for a in actions]), dtype=torch.float64)
        rotation = chordal_mean(quat_wxyz_to_matrix(quats, validate=False), torch.as_tensor(w))
        out[arm] = {"target_pos": sum(wi * a[arm]["target_pos"] for wi, a in zip(w, actions)),
                    "target_quat_wxyz": matrix_to_quat_wxyz(rotation).numpy(),
                    "gripper": sum(wi * a[arm]["gripper"] for wi, a in zip(w, actions))}
    return out


@dataclass
class TimedChunk:
    """A chunk with the tick of the observation it was predicted from and the tick it arrived at.

    Attributes:
        actions: ``{arm: {field: (T, ...)}}``; step ``k`` is the target for tick ``start + k``.
        start: tick of the observation the chunk was predicted from.
        arrival: first tick the chunk may be executed at (``>= start``).
    """

    actions: Chunk
    start: int
    arrival: int
    length: int = field(init=False)

    def __post_init__(self) -> None:
        self.length = chunk_length(self.actions)
        if self.arrival < self.start:
            raise ValueError(f"arrival: expected a tick >= start = {self.start}, got {self.arrival}")

    @property
    def end(self) -> int:
        """One past the last tick the chunk covers."""
        return self.start + self.length

    def covers(self, tick: int) -> bool:
        return self.arrival <= tick < self.end

    def at(self, tick: int) -> Action:
        return _step(self.actions, tick - self.start)


class ChunkBlender:
    """The chunks received so far and the action each tick gets from them (see the module docstring).

    Args:
        mode: ``"none"``, ``"ensemble"`` or ``"crossfade"``.
        ensemble_decay: ACT's ``k`` in the weights ``exp(-k i)`` (``"ensemble"``); 0 gives equal weights, larger
            values favour the older chunks (as ACT does).
        crossfade_steps: longest fade in ticks (``"crossfade"``; ``None``: the whole overlap).
    """

    def __init__(self, mode: str = "none", *, ensemble_decay: float = 0.01, crossfade_steps: int | None = None) -> None:
        if mode not in BLENDINGS:
            raise ValueError(f"mode: expected one of {list(BLENDINGS)}, got {mode!r}")
        if not (isinstance(ensemble_decay, (int, float)) and math.isfinite(ensemble_decay) and ensemble_decay >= 0):
            raise ValueError(f"ensemble_decay: expected a non-negative number, got {ensemble_decay!r}")
        if crossfade_steps is not None and (not isinstance(crossfade_steps, int) or crossfade_steps < 0):
            raise ValueError(f"crossfade_steps: expected a non-negative int or None, got {crossfade_steps!r}")
        self.mode, self.ensemble_decay, self.crossfade_steps = mode, float(ensemble_decay), crossfade_steps
        self.chunks: list[TimedChunk] = []
        self._fade: list[int] = []  # per chunk: its fade length L (crossfade)

    def reset(self) -> None:
        """Forget every chunk (a new episode)."""
        self.chunks.clear()
        self._fade.clear()

    def add(self, chunk: TimedChunk) -> None:
        """Receive a chunk; chunks must come in the order of their observations."""
        if not isinstance(chunk, TimedChunk):
            raise TypeError(f"chunk: expected a TimedChunk, got {type(chunk).__name__}")
        if self.chunks and chunk.start < self.chunks[-1].start:
            raise ValueError(f"chunk.start: expected >= {self.chunks[-1].start} (the previous chunk's), got {chunk.start}")
        overlap = max(0, self.covered_until() - chunk.arrival) if self.chunks else 0
        if self.crossfade_steps is not None:
            overlap = min(overlap, self.crossfade_steps)
        self.chunks.append(chunk)
        self._fade.append(overlap)
        self._prune(chunk.arrival)

    def covered_until(self) -> int:
        """One past the last tick any chunk covers (``0`` without chunks)."""
        return max((c.end for c in self.chunks), default=0)

    def _prune(self, now: int) -> None:
        # chunks that end before `now` can never contribute again
        keep = [i for i, c in enumerate(self.chunks) if c.end > now]
        if len(keep) != len(self.chunks):
            self.chunks = [self.chunks[i] for i in keep]
            self._fade = [self._fade[i] for i in keep]

    def action_at(self, tick: int) -> Action | None:
        """The action for ``tick``, or ``None`` when no chunk that has arrived covers it (the queue ran dry)."""
        live = [i for i, c in enumerate(self.chunks) if c.covers(tick)]
        if not live:
            return None
        if self.mode == "none":
            return self.chunks[live[-1]].at(tick)
        if self.mode == "ensemble":  # oldest first: weights exp(-k i)
            weights = np.exp(-self.ensemble_decay * np.arange(len(live)))
            return mean_action([self.chunks[i].at(tick) for i in live], weights)
        # crossfade: start from the newest chunk at full weight, fold the newer ones in with their ramps
        j = live[-1]
        while j > 0 and self._weight(j, tick) < 1.0 and self.chunks[j - 1].covers(tick):
            j -= 1
        out = self.chunks[j].at(tick)
        for i in range(j + 1, len(self.chunks)):
            if self.chunks[i].covers(tick):
                out = blend_actions(out, self.chunks[i].at(tick), self._weight(i, tick))
        return out

    def _weight(self, i: int, tick: int) -> float:
        fade = self._fade[i]
        if fade <= 0:
            return 1.0
        return min(1.0, (tick - self.chunks[i].arrival + 1) / (fade + 1))
