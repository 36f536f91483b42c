"""A synthetic "reach the cube" task with calibrated cameras, for tests, benchmarks and smoke runs.

No simulator is needed: a small numpy ray caster renders a checkered table, a red cube marker and
the gripper as seen from a fixed ``agentview`` camera and a ``wrist`` camera that moves with the
end effector (both pinhole, OpenCV frames, pixel centres at integer coordinates). The scripted
expert moves each end effector towards a point above its cube at up to 2 cm per step, turning
about z towards the cube's yaw, and closes the gripper once there. The cube position is visible
only in the images, so a policy has to read the cameras to solve it: a real, if easy,
visuomotor task. The whole scene may be moved by a random rigid transform per episode
(``randomize_world=True``), which an SE(3)-equivariant policy does not notice.

``python -m raven.synthetic OUT_DIR --episodes 20`` writes a dataset in the RAVEN episode format.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geotok.groups import matrix_to_quat_wxyz
from raven.sim.planar import rot_z

__all__ = ["render", "make_episode", "write_synthetic_dataset"]

IMAGE_SIZE = 84


def _look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world (OpenCV: z forward, y down) looking from ``eye`` at ``target``."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = eye
    return T


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    """float64 ``(w, x, y, z)``, ``w >= 0``, of a rotation matrix: geotok's conversion, right at every angle
    (the gripper's frame, z pointing down, is a half turn)."""
    return matrix_to_quat_wxyz(torch.as_tensor(R, dtype=torch.float64)).numpy()


def intrinsics(size: int = IMAGE_SIZE, fovy_deg: float = 60.0) -> np.ndarray:
    f = 0.5 * size / np.tan(np.deg2rad(fovy_deg) / 2)
    c = (size - 1) / 2
    return np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]])


def render(K: np.ndarray, cam_to_world: np.ndarray, spheres: list[tuple[np.ndarray, float, tuple]], world: np.ndarray,
           size: int = IMAGE_SIZE) -> np.ndarray:
    """Ray-cast a checkered table (z = 0 in the scene frame) and coloured spheres.

    Args:
        K: intrinsics; cam_to_world: 4x4 (OpenCV); spheres: (centre (world), radius, rgb);
        world: scene-to-world 4x4 (the table lies in its z = 0 plane).

    Returns:
        ``uint8[size, size, 3]``, row 0 at the top.
    """
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    pix = np.stack([u, v, np.ones_like(u)], -1)
    d_cam = pix @ np.linalg.inv(K).T
    d = d_cam @ cam_to_world[:3, :3].T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = cam_to_world[:3, 3]
    img = np.empty((size, size, 3))
    img[:] = (0.55, 0.65, 0.8)  # sky
    # table plane in the scene frame
    n, p0 = world[:3, 2], world[:3, 3]
    denom = d @ n
    s = np.where(np.abs(denom) > 1e-9, ((p0 - o) @ n) / np.where(np.abs(denom) > 1e-9, denom, 1.0), -1.0)
    hit = s > 0
    pts = o + s[..., None] * d
    local = (pts - p0) @ world[:3, :3]
    checker = (np.floor(local[..., 0] / 0.1) + np.floor(local[..., 1] / 0.1)) % 2
    table = np.where(checker[..., None] > 0, (0.75, 0.72, 0.6), (0.45, 0.42, 0.35))
    depth = np.where(hit, s, np.inf)
    img = np.where(hit[..., None], table, img)
    for centre, radius, rgb in spheres:
        oc = o - centre
        b = d @ oc
        c = oc @ oc - radius**2
        disc = b * b - c
        t = -b - np.sqrt(np.maximum(disc, 0))
        ok = (disc > 0) & (t > 1e-3) & (t < depth)
        shade = np.clip(0.6 + 0.4 * (-(d @ world[:3, 2])), 0.3, 1.0)
        img = np.where(ok[..., None], np.asarray(rgb) * shade[..., None], img)
        depth = np.where(ok, t, depth)
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def make_episode(rng: np.random.Generator, *, num_arms: int = 1, steps: int = 30, randomize_world: bool = False,
                 size: int = IMAGE_SIZE) -> tuple[list[dict], list[dict]]:
    """One scripted episode: ``(observations, actions)`` lists in the RAVEN data contract."""
    world = np.eye(4)
    if randomize_world:
        a = rng.normal(size=3)
        angle = rng.uniform(0, np.pi)
        axis = a / np.linalg.norm(a)
        Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        world[:3, :3] = np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx
        world[:3, 3] = rng.uniform(-1, 1, 3)
    to_w = lambda p: world[:3, :3] @ p + world[:3, 3]  # noqa: E731
    names = [f"robot{i}" for i in range(num_arms)]
    cubes = [np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2) + 0.3 * (i - (num_arms - 1) / 2), 0.03])
             for i in range(num_arms)]
    cube_yaw = [rng.uniform(-np.pi / 2, np.pi / 2) for _ in range(num_arms)]
    pos = [np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15) + 0.3 * (i - (num_arms - 1) / 2),
                     rng.uniform(0.25, 0.35)]) for i in range(num_arms)]
    yaw = [rng.uniform(-0.3, 0.3) for _ in range(num_arms)]
    grip = [-1.0] * num_arms
    K = intrinsics(size)
    agent = _look_at(np.array([0.6, 0.0, 0.55]), np.array([0.0, 0.0, 0.05]))
    down = np.diag([1.0, -1.0, -1.0])  # gripper frame: z pointing down at the table
    observations, actions = [], []
    for _ in range(steps):
        R = [down @ rot_z(-y) for y in yaw]
        cube_spheres = [(to_w(c), 0.04, (0.85, 0.1, 0.1)) for c in cubes]
        spheres = cube_spheres + [(to_w(p), 0.02, (0.1, 0.2, 0.9)) for p in pos]
        cams = {}
        agent_w = world @ agent
        cams["agentview"] = agent_w
        # wrist camera: 10 cm behind and above the gripper, looking along its z
        wrist = np.eye(4)
        wrist[:3, :3] = R[0] @ rot_z(np.pi / 2)
        wrist[:3, 3] = pos[0] + R[0] @ np.array([0.0, 0.0, -0.12])
        cams["wrist"] = world @ wrist
        obs = {"cameras": {}, "robots": {}}
        for name, T in cams.items():
            visible = spheres if name == "agentview" else cube_spheres  # the wrist camera does not see its gripper
            obs["cameras"][name] = {
                "rgb": render(K, T, visible, world, size), "intrinsics": K.copy(), "extrinsics": T.copy(),
                "model": "pinhole", "distortion": None,
            }
        for i, n in enumerate(names):
            Rw = world[:3, :3] @ R[i]
            width = 0.04 if grip[i] < 0 else 0.01
            obs["robots"][n] = {"eef_pos": to_w(pos[i]), "eef_quat_wxyz": _quat_wxyz(Rw),
                                "gripper": np.array([width, -width])}
        act = {}
        for i, n in enumerate(names):
            goal = cubes[i] + np.array([0.0, 0.0, 0.06])
            step = goal - pos[i]
            dist = np.linalg.norm(step)
            if dist > 0.02:
                step = step / dist * 0.02
            pos[i] = pos[i] + step
            dyaw = np.clip(cube_yaw[i] - yaw[i], -0.1, 0.1)
            yaw[i] = yaw[i] + dyaw
            if np.linalg.norm(goal - pos[i]) < 0.01:
                grip[i] = 1.0
            Rw = world[:3, :3] @ (down @ rot_z(-yaw[i]))
            act[n] = {"target_pos": to_w(pos[i]), "target_quat_wxyz": _quat_wxyz(Rw), "gripper": np.array([grip[i]])}
        observations.append(obs)
        actions.append(act)
    return observations, actions


def write_synthetic_dataset(root: str | Path, episodes: int = 20, *, seed: int = 0, num_arms: int = 1,
                            steps: int = 30, randomize_world: bool = False, size: int = IMAGE_SIZE) -> Path:
    """Write ``episodes`` scripted episodes to ``root`` with :class:`raven.data.DatasetWriter`."""
    from raven.data import DatasetWriter, Episode

    rng = np.random.default_rng(seed)
    writer = DatasetWriter(root, {"task": "synthetic_reach", "control_freq": 20.0,
                                  "metadata": {"generator": "raven.synthetic", "seed": seed}})
    for e in range(episodes):
        obs, act = make_episode(rng, num_arms=num_arms, steps=steps, randomize_world=randomize_world, size=size)
        writer.add_episode(Episode.from_steps(obs, act, metadata={"seed": seed, "episode": e}))
    return Path(root)


def main(argv: Any = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--arms", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--randomize-world", action="store_true")
    a = p.parse_args(argv)
    write_synthetic_dataset(a.out, a.episodes, seed=a.seed, num_arms=a.arms, steps=a.steps,
                            randomize_world=a.randomize_world)
    print(f"wrote {a.episodes} episodes to {a.out}")


if __name__ == "__main__":
    main()
