"""Typed observations (raven.observation): validated once at the boundary, trusted by the model.

- the forward pass of the policy (``RavenModel.sample`` / ``predict_absolute`` on a prepared
  observation, two cameras and two arms) makes no call that would synchronise host and device;
- the typed path gives the numbers of the dict path, to the last bit;
- the processor is equivariant: moving the world moves the extrinsics and the poses by ``g`` and
  leaves images, camera models and gripper states alone;
- bad input is refused at the boundary with a message naming the field.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.cameras import FisheyeCamera, PinholeCamera
from geotok.groups import SE3
from geotok.testing import assert_equivariant, assert_no_host_sync, count_host_syncs, invariant
from geotok.testing import left_multiply_poses

from raven.observation import ArmState, CameraView, Observation, ObservationProcessor, pose_from_pos_quat_wxyz
from raven.policy import RavenPolicy
from test_model_equivariance import IMAGE, _random_actions, g_elements, make_model, move_world, random_obs, tiny_config


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/raven/conftest.py


def processor_for(cfg) -> ObservationProcessor:
    m = cfg.model
    return ObservationProcessor(m.cameras, m.camera_models, m.robots, m.gripper_dims, m.n_obs_steps)


def test_forward_pass_makes_no_host_sync():
    """Two cameras (pinhole and fisheye) and two arms: zero synchronising calls once the observation is typed."""
    cfg = tiny_config(2)
    model = make_model(cfg)
    obs = random_obs(cfg, batch=2, seed=3)
    noise = torch.randn(model.noise_shape(2), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    with count_host_syncs() as boundary:
        typed = model.prepare_observation(obs)
    assert boundary.total > 0  # the checks run here, once
    rel = assert_no_host_sync(model.sample, typed, noise=noise)
    absolute = assert_no_host_sync(model.predict_absolute, typed, noise=noise)
    # the dict path validates first and then runs the same forward pass
    torch.testing.assert_close(rel, model.sample(obs, noise=noise), rtol=0, atol=0)
    for arm, fields in model.predict_absolute(obs, noise=noise).items():
        for k, v in fields.items():
            torch.testing.assert_close(absolute[arm][k], v, rtol=0, atol=0)


def test_training_loss_makes_no_host_sync_on_a_prepared_batch():
    """The training loop checks and types the batch on the host (``RavenModel.prepare_batch``, called by
    ``raven.training``); the loss on it (k draws per observation, padded steps masked) then reads no tensor value
    back, and equals the loss on the dict."""
    cfg = tiny_config(2)
    cfg.flow.samples_per_observation, cfg.flow.mask_padded_actions = 3, True
    model = make_model(cfg)
    batch = {"obs": random_obs(cfg, batch=2, seed=5), "action": _random_actions(cfg, 2, 6)}
    batch["action_is_pad"] = torch.zeros(2, cfg.model.horizon, dtype=torch.bool)
    batch["action_is_pad"][1, -3:] = True
    prepared = model.prepare_batch(batch)
    typed = assert_no_host_sync(model.compute_loss, prepared, generator=torch.Generator().manual_seed(1))
    plain = model.compute_loss(batch, generator=torch.Generator().manual_seed(1))
    for key in ("loss", "loss_translation", "loss_rotation", "loss_gripper"):
        torch.testing.assert_close(typed[key], plain[key], rtol=0, atol=0)
    bad = {**batch, "action": {**batch["action"]}}
    arm = cfg.model.robots[0]
    bad["action"][arm] = {**bad["action"][arm], "target_pos": bad["action"][arm]["target_pos"].clone()}
    bad["action"][arm]["target_pos"][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match=rf"action\['{arm}'\]\.target_pos"):  # refused where it enters, by name
        model.prepare_batch(bad)


def test_policy_prepares_the_history_once_on_the_host():
    cfg = tiny_config(1, cameras=("front",), models=("pinhole",))
    model = make_model(cfg)
    policy = RavenPolicy(model, cfg)
    calls = []
    prepare = model.prepare_observation
    model.prepare_observation = lambda obs: calls.append(obs) or prepare(obs)  # type: ignore[method-assign]
    rng = np.random.default_rng(0)
    pose = SE3.random((), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    pos, quat = pose.to_pos_quat_wxyz()
    step = {
        "cameras": {"front": {"rgb": rng.integers(0, 256, (IMAGE, IMAGE, 3), dtype=np.uint8),
                              "intrinsics": np.array([[30.0, 0, 17.5], [0, 30.0, 17.5], [0, 0, 1]]),
                              "extrinsics": SE3.random((), generator=torch.Generator().manual_seed(1),
                                                       dtype=torch.float64).as_matrix().numpy(),
                              "model": "pinhole", "distortion": None}},
        "robots": {"robot0": {"eef_pos": pos.numpy(), "eef_quat_wxyz": quat.numpy(), "gripper": np.zeros(2)}},
    }
    chunk = policy.predict_action_chunk(step)
    raw = [c for c in calls if not isinstance(c, Observation)]  # later calls get the typed value and pass it on
    assert len(raw) == 1 and raw[0]["cameras"]["front"]["rgb"].device.type == "cpu"
    assert chunk["robot0"]["target_pos"].shape == (cfg.model.horizon, 3)
    bad = dict(step, robots={"robot0": dict(step["robots"]["robot0"], eef_quat_wxyz=np.zeros(4))})
    with pytest.raises(ValueError, match=r"obs\['robots'\]\['robot0'\]: expected a finite position and a non-zero quaternion"):
        policy.predict_action_chunk(bad)


def _typed_fields(processor):
    """The processor as a function of the observation dict, its outputs flat: ``{"kind.name": value}``."""

    def fn(obs):
        typed = processor(obs, dtype=torch.float64)
        out = {}
        for c, v in typed.cameras.items():
            out |= {f"extrinsics.{c}": v.extrinsics, f"intrinsics.{c}": v.camera.intrinsics, f"image.{c}": v.image.double()}
        for a, arm in typed.arms.items():
            out |= {f"pose.{a}": arm.pose, f"gripper.{a}": arm.gripper}
        return out

    return fn


@settings(max_examples=10, deadline=None)
@given(g=g_elements, seed=st.integers(0, 2**16), num_arms=st.sampled_from([1, 2]))
def test_processor_is_equivariant(g, seed, num_arms):
    cfg = tiny_config(num_arms)
    obs = random_obs(cfg, batch=2, seed=seed)
    fn = _typed_fields(processor_for(cfg))
    moves = ("extrinsics", "pose")
    outputs = {k: left_multiply_poses if k.split(".")[0] in moves else invariant for k in fn(obs)}
    assert_equivariant(fn, (obs,), (move_world,), outputs, g, atol=1e-9, rtol=1e-9)


def test_processor_builds_typed_values():
    cfg = tiny_config(2)
    obs = random_obs(cfg, batch=3, seed=1)
    typed = processor_for(cfg)(obs, dtype=torch.float32)
    assert isinstance(typed, Observation) and typed.batch_shape == (3, cfg.model.n_obs_steps)
    front, wrist = typed.cameras["front"], typed.cameras["wrist"]
    assert isinstance(front, CameraView) and isinstance(front.camera, PinholeCamera)
    assert isinstance(wrist.camera, FisheyeCamera) and wrist.camera.batch_shape == (3, cfg.model.n_obs_steps)
    assert front.extrinsics.dtype == torch.float32 and front.image.dtype == torch.uint8
    assert isinstance(typed.arms["robot1"], ArmState) and typed.eef_poses().shape == (3, cfg.model.n_obs_steps, 2)
    q = obs["robots"]["robot0"]["eef_quat_wxyz"].float()
    expected = pose_from_pos_quat_wxyz(obs["robots"]["robot0"]["eef_pos"].float(), q)
    torch.testing.assert_close(typed.arms["robot0"].pose.as_matrix(), expected.as_matrix(), rtol=0, atol=0)
    # an Observation passes through, cast but not checked again
    with count_host_syncs() as syncs:
        again = processor_for(cfg)(typed, dtype=torch.float64)
    assert syncs.total == 0 and again.arms["robot0"].pose.dtype == torch.float64


def test_bad_observations_are_refused_at_the_boundary():
    cfg = tiny_config(2)
    proc = processor_for(cfg)
    obs = random_obs(cfg, batch=2, seed=2)

    def edit(camera=None, robot=None, **fields):
        out = {"cameras": dict(obs["cameras"]), "robots": dict(obs["robots"])}
        if camera:
            out["cameras"][camera] = dict(obs["cameras"][camera], **fields)
        if robot:
            out["robots"][robot] = dict(obs["robots"][robot], **fields)
        return out

    with pytest.raises(ValueError, match=r"obs: expected a dict with 'cameras' and 'robots'"):
        proc({"cameras": {}})
    with pytest.raises(ValueError, match=r"obs: cameras \['wrist'\] missing"):
        proc({"cameras": {"front": obs["cameras"]["front"]}, "robots": obs["robots"]})
    with pytest.raises(ValueError, match=r"obs: robots \['robot1'\] missing"):
        proc({"cameras": obs["cameras"], "robots": {"robot0": obs["robots"]["robot0"]}})
    with pytest.raises(ValueError, match=r"obs: rgb expected \(B, 2, 3, h, w\), got \(2, 3, 36, 36\)"):
        proc(edit("front", rgb=obs["cameras"]["front"]["rgb"][:, 0]))
    with pytest.raises(TypeError, match=r"obs\['cameras'\]\['wrist'\]\['rgb'\]: expected a uint8 tensor"):
        proc(edit("wrist", rgb=obs["cameras"]["wrist"]["rgb"].float()))
    with pytest.raises(ValueError, match=r"obs\['cameras'\]\['front'\]\['intrinsics'\]: expected shape \(2, 2, 3, 3\)"):
        proc(edit("front", intrinsics=obs["cameras"]["front"]["intrinsics"][:1]))
    K = obs["cameras"]["front"]["intrinsics"].clone()
    K[..., 0, 0] = -K[..., 0, 0]
    with pytest.raises(ValueError, match=r"obs\[.cameras.\]\[.front.\]: intrinsics"):
        proc(edit("front", intrinsics=K))
    M = obs["cameras"]["front"]["extrinsics"].clone()
    M[0, 0, 0, 3] = float("nan")
    with pytest.raises(ValueError, match=r"obs\['cameras'\]\['front'\]\['extrinsics'\]: expected a rigid camera-to-world"):
        proc(edit("front", extrinsics=M))
    with pytest.raises(ValueError, match=r"obs\['robots'\]\['robot1'\]\['gripper'\]: expected shape \(2, 2, 2\)"):
        proc(edit(robot="robot1", gripper=obs["robots"]["robot1"]["gripper"][..., :1]))
    with pytest.raises(ValueError, match=r"obs\['robots'\]\['robot0'\]: expected a finite position and a non-zero"):
        proc(edit(robot="robot0", eef_quat_wxyz=torch.zeros(2, 2, 4, dtype=torch.float64)))
    with pytest.raises(ValueError, match=r"obs\['robots'\]\['robot0'\]: expected an 'eef_pos' entry"):
        proc({"cameras": obs["cameras"], "robots": {**obs["robots"], "robot0": {"gripper": obs["robots"]["robot0"]["gripper"]}}})
