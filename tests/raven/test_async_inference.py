"""Asynchronous chunk inference and chunk blending, with a fake clock and a predictor of known latency.

The stand-in policy predicts, from the observation of tick ``s``, a chunk whose step ``k`` targets ``x = (s + k) mm``
plus a per-chunk offset: a correctly aligned chunk gives every tick ``tick mm`` (+ offset), so any misalignment or
stale chunk shows in the commanded positions, and the offsets make the chunk boundaries jump unless blended.
"""

from __future__ import annotations

import math
from concurrent.futures import Future

import numpy as np
import pytest
import torch
import yaml
from example_scripts import load_script
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from geotok.groups import SE3
from geotok.groups.so3 import geodesic_angle, quat_wxyz_to_matrix
from geotok.testing import strategies as gst
from raven.blending import ChunkBlender, TimedChunk, blend_actions
from raven.real.async_inference import AsyncChunkScheduler, InferenceSettings, make_action_source
from raven.real.config import ConfigError, RobotConfig
from raven.real.control_loop import ControlLoop
from raven.real.protocols import ArmState, CameraFrame
from raven.real.safety import SafetyFilter, SafetyLimits

H, N = 16, 8  # horizon, executed steps


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(0.0, dt)


class LatencyExecutor:
    """Runs a prediction lazily: its future is done ``latency`` (fake) seconds after the submission."""

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock

    def submit(self, fn, *args):
        clock, t_submit = self.clock, self.clock.t

        class _Future(Future):
            def done(self):
                return clock.t >= t_submit + fn.__self__.policy.latency - 1e-12

            def result(self, timeout=None):
                now = clock.t
                clock.t = t_submit  # the prediction runs from the submission; it advances the clock by its latency
                out = fn(*args)
                clock.t = max(now, clock.t)
                return out

        return _Future()


class ChunkPolicy:
    """observe/history_batch/predict_chunk with a fake latency (advances the fake clock) and per-chunk offsets."""

    def __init__(self, clock: FakeClock, latency: float, offset: float = 0.0) -> None:
        self.clock, self.latency, self.offset = clock, latency, offset
        self.history: list[int] = []
        self.resets = self.predictions = 0

    def reset(self):
        self.history.clear()
        self.resets += 1

    def observe(self, obs):
        self.history.append(int(obs["tick"]))

    def history_batch(self):
        return list(self.history[-2:])

    def predict_chunk(self, history):
        self.clock.t += self.latency
        s = history[-1]
        off = self.offset * (self.predictions % 2)  # alternate chunks disagree by `offset`
        self.predictions += 1
        k = np.arange(H, dtype=np.float64)
        pos = np.stack([(s + k) * 1e-3 + off, np.zeros(H), np.full(H, 0.5)], -1)
        angle = (s + k) * 1e-3 + off
        quat = np.stack([np.cos(angle / 2), np.zeros(H), np.zeros(H), np.sin(angle / 2)], -1)
        return {"robot0": {"target_pos": pos, "target_quat_wxyz": quat, "gripper": np.zeros((H, 1))}}


def run_ticks(latency, ticks=40, period=0.2, blending="none", offset=0.0, margin=0.05):
    clock = FakeClock()
    policy = ChunkPolicy(clock, latency, offset)
    source = make_action_source(policy, InferenceSettings("async", blending, margin_s=margin), period=period,
                                n_action_steps=N, clock=clock, executor=LatencyExecutor(clock))
    source.reset()
    actions, infos = [], []
    next_tick = 0.0
    for tick in range(ticks):  # as ControlLoop.run: after an overrun the next tick starts at once
        clock.t = max(clock.t, next_tick)
        next_tick = clock.t + period
        action, info = source.next_action({"tick": tick}, tick)
        actions.append(action["robot0"])
        infos.append(info)
    source.close()
    return actions, infos, source


@pytest.mark.parametrize("latency", [0.05, 0.37, 1.1])
def test_chunks_are_aligned_to_the_current_tick_and_the_queue_never_runs_dry(latency):
    actions, infos, source = run_ticks(latency)
    # every tick commands the target for *that* tick, whatever the latency
    x = np.array([a["target_pos"][0] for a in actions])
    np.testing.assert_allclose(x, np.arange(len(actions)) * 1e-3, atol=1e-12)
    d = math.ceil((latency + 0.05) / 0.2)
    assert source.delay_ticks() == d
    assert [i.starved for i in infos].count(True) == 1 and infos[0].starved  # only the first tick waits
    new = [t for t, i in enumerate(infos) if i.new_chunk]
    assert new[0] == 0 and new[1] <= N and set(np.diff(new[1:])) == {N}  # on time for every boundary, N ticks apart
    late = math.ceil(latency / 0.2 - 1e-9)  # ticks from the observation to the first tick after the result
    for t in new[1:]:
        assert infos[t].ticks_late == late and infos[t].chunk_start == t - late  # its first `late` steps skipped
        assert infos[t - late].requested
    assert all(i.latency_s == pytest.approx(latency) for i in infos)


def test_a_prediction_slower_than_the_horizon_starves_but_stays_aligned():
    actions, infos, _ = run_ticks(latency=2.5, ticks=50)  # 13 ticks > horizon - n_action_steps = 8
    x = np.array([a["target_pos"][0] for a in actions])
    np.testing.assert_allclose(x, np.arange(50) * 1e-3, atol=1e-12)
    assert sum(i.starved for i in infos) > 1


def _jumps(actions):
    pos = np.array([a["target_pos"] for a in actions])
    R = quat_wxyz_to_matrix(torch.as_tensor(np.array([a["target_quat_wxyz"] for a in actions])))
    return np.linalg.norm(np.diff(pos, axis=0), axis=-1), geodesic_angle(R[1:], R[:-1]).numpy()


def test_crossfade_and_ensembling_soften_the_boundary_jumps():
    off = 0.02  # alternate chunks disagree by 2 cm and 0.02 rad
    jumps = {}
    for mode in ("none", "ensemble", "crossfade"):
        actions, _, _ = run_ticks(0.37, ticks=48, blending=mode, offset=off)
        dp, dr = _jumps(actions)
        jumps[mode] = (dp.max(), dr.max())
    assert jumps["none"][0] == pytest.approx(off + 1e-3, abs=1e-9)  # the full disagreement in one tick
    assert jumps["none"][1] == pytest.approx(off + 1e-3, abs=1e-9)
    for mode in ("ensemble", "crossfade"):
        assert jumps[mode][0] < 0.6 * jumps["none"][0] and jumps[mode][1] < 0.6 * jumps["none"][1], (mode, jumps)
    # the crossfade spreads the disagreement over the overlap: no step larger than off / (overlap + 1) + 1 mm;
    # the previous chunk covers at least H - N - d ticks after the new one arrives (d = 3 ticks at 0.37 s)
    overlap = H - N - 3
    assert jumps["crossfade"][0] <= off / (overlap + 1) + 1e-3 + 1e-9


def test_ensemble_weights_follow_act():
    a = {"robot0": {"target_pos": np.zeros((4, 3)), "target_quat_wxyz": np.tile([1.0, 0, 0, 0], (4, 1)),
                    "gripper": -np.ones((4, 1))}}
    theta = 0.8  # b's rotation: 0.8 rad about z
    b = {"robot0": {"target_pos": np.ones((4, 3)),
                    "target_quat_wxyz": np.tile([math.cos(theta / 2), 0, 0, math.sin(theta / 2)], (4, 1)),
                    "gripper": np.ones((4, 1))}}
    blender = ChunkBlender("ensemble", ensemble_decay=0.5)
    blender.add(TimedChunk(a, start=0, arrival=0))
    blender.add(TimedChunk(b, start=2, arrival=2))
    w_new = math.exp(-0.5) / (1 + math.exp(-0.5))  # ACT: the older chunk weighs more
    out = blender.action_at(3)["robot0"]
    np.testing.assert_allclose(out["target_pos"], w_new * np.ones(3), atol=1e-12)
    np.testing.assert_allclose(out["gripper"], [2 * w_new - 1], atol=1e-12)
    # the rotation: the chordal mean about z, at the angle atan2(w_new sin theta, w_old + w_new cos theta)
    phi = math.atan2(w_new * math.sin(theta), (1 - w_new) + w_new * math.cos(theta))
    np.testing.assert_allclose(out["target_quat_wxyz"], [math.cos(phi / 2), 0, 0, math.sin(phi / 2)], atol=1e-9)
    assert blender.action_at(1)["robot0"]["gripper"][0] == -1.0  # before b arrived
    assert blender.action_at(5)["robot0"]["gripper"][0] == 1.0  # a ended
    assert blender.action_at(6) is None


@settings(max_examples=25)
@given(g=gst.se3_elements(), h=gst.se3_elements(), w=st.floats(0.0, 1.0))
def test_blend_actions_interpolates_on_se3(g, h, w):
    def action(pose, grip):
        p, q = pose.to_pos_quat_wxyz()
        return {"robot0": {"target_pos": p.numpy(), "target_quat_wxyz": q.numpy(), "gripper": np.array([grip])}}

    # a relative rotation of (nearly) pi has two shortest arcs: the slerp may take either
    assume(float(geodesic_angle(g.rotation, h.rotation)) < math.pi - 1e-3)
    a, b = action(g, -1.0), action(h, 1.0)
    out = blend_actions(a, b, w)["robot0"]
    expected = g.interpolate(h, w)
    p, q = expected.to_pos_quat_wxyz()
    np.testing.assert_allclose(out["target_pos"], p.numpy(), atol=1e-9 * (1 + float(p.abs().max())))
    R = quat_wxyz_to_matrix(torch.as_tensor(out["target_quat_wxyz"]))
    assert float(geodesic_angle(R, expected.rotation)) < 1e-7
    np.testing.assert_allclose(out["gripper"], [2 * w - 1], atol=1e-12)
    assert blend_actions(a, b, 0.0) is a and blend_actions(a, b, 1.0) is b


def test_bad_settings_and_chunks_are_refused_by_name():
    with pytest.raises(ValueError, match="mode: expected one of"):
        ChunkBlender("average")
    with pytest.raises(ValueError, match="inference.blending: 'crossfade' needs mode 'async'"):
        InferenceSettings("sync", "crossfade").validate()
    with pytest.raises(ValueError, match="inference.margin_s: expected a non-negative number"):
        InferenceSettings("async", margin_s=-1).validate()
    with pytest.raises(ValueError, match=r"chunk\['robot0'\]: expected the field 'gripper'"):
        TimedChunk({"robot0": {"target_pos": np.zeros((2, 3)), "target_quat_wxyz": np.zeros((2, 4))}}, 0, 0)
    with pytest.raises(ValueError, match="arrival: expected a tick >= start"):
        TimedChunk(ChunkPolicy(FakeClock(), 0).predict_chunk([3]), start=3, arrival=2)
    with pytest.raises(TypeError, match=r"asynchronous inference needs .* lacks \['observe', 'history_batch'"):
        AsyncChunkScheduler(type("P", (), {"reset": None, "predict_chunk": None})(), 0.2, 8, ChunkBlender())


def test_the_robot_yaml_inference_section():
    base = {"backend": "sim", "safety": {"stale_frame_timeout_s": 1.0}}
    cfg = RobotConfig.from_dict(base)
    assert cfg.inference.mode == "sync"
    cfg = RobotConfig.from_dict({**base, "inference": {"mode": "async", "blending": "ensemble", "margin_s": 0.1}})
    assert (cfg.inference.mode, cfg.inference.blending, cfg.inference.margin_s) == ("async", "ensemble", 0.1)
    with pytest.raises(ConfigError, match=r"inference: unknown keys \['blend'\]"):
        RobotConfig.from_dict({**base, "inference": {"blend": "ensemble"}})
    with pytest.raises(ConfigError, match="inference.mode: expected one of"):
        RobotConfig.from_dict(yaml.safe_load("backend: sim\ninference: {mode: background}"))


# -- the whole loop, with stand-in hardware and a fake clock ---------------------------------------------------------


class FakeArm:
    name = "robot0"

    def __init__(self, clock):
        self.clock, self.commands, self.stops = clock, [], 0
        self.pose = SE3.from_pos_quat_wxyz(torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64),
                                           torch.tensor([1.0, 0, 0, 0], dtype=torch.float64))

    def connect(self): pass
    def close(self): pass
    def __enter__(self): return self
    def __exit__(self, *a): pass
    def read_state(self): return ArmState(self.pose, np.zeros(1), self.clock())
    def command(self, command): self.commands.append(command)
    def stop(self): self.stops += 1


class FakeCamera:
    name = "agentview"

    def __init__(self, clock):
        self.clock = clock

    def connect(self): pass
    def close(self): pass
    def __enter__(self): return self
    def __exit__(self, *a): pass

    def grab(self):
        return CameraFrame(np.zeros((8, 8, 3), np.uint8), self.clock(), np.eye(3), np.eye(4), "pinhole")


class LoopPolicy(ChunkPolicy):
    """ChunkPolicy behind the loop: the tick comes from the number of observations; also select_action (sync)."""

    horizon, n_action_steps = H, N

    def observe(self, obs):
        self.history.append(len(self.history))

    def select_action(self, obs):  # synchronous: predict inside the tick every N ticks
        self.observe(obs)
        if (len(self.history) - 1) % N == 0:
            self._chunk = self.predict_chunk(self.history_batch())
        k = (len(self.history) - 1) % N
        return {"robot0": {f: v[k] for f, v in self._chunk["robot0"].items()}}


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_the_loop_with_a_slow_policy_overruns_only_synchronously(mode):
    clock = FakeClock()
    policy = LoopPolicy(clock, latency=0.37)  # the paper preset on one CPU thread
    arm = FakeArm(clock)
    limits = SafetyLimits(workspace_min=(-1, -1, 0), workspace_max=(1, 1, 1), max_translation_per_step=0.05,
                          max_rotation_per_step=0.5, stale_frame_timeout_s=5.0, sync_tolerance_s=1.0)
    loop = ControlLoop(arm, {"agentview": FakeCamera(clock)}, policy, SafetyFilter(limits), rate_hz=5.0,
                       max_steps=40, clock=clock, sleep=clock.sleep, inference=InferenceSettings(mode, margin_s=0.05))
    if mode == "async":
        loop.actions.executor = LatencyExecutor(clock)
        loop.actions._own_executor = False
    result = loop.run()
    assert result.reason == "max_steps" and result.steps == 40 and arm.stops == 1
    x = [float(c.pose.translation[0]) for c in arm.commands]
    np.testing.assert_allclose(x, np.arange(40) * 1e-3, atol=1e-9)  # both modes command the target of each tick
    if mode == "sync":
        assert result.overruns == 5 and result.chunks == 0  # the ticks that predict: 0, 8, 16, 24, 32
    else:
        assert result.overruns == 1 and result.starved_ticks == 1  # only the first tick waits
        assert result.chunks == 6  # at ticks 0, 7, 15, 23, 31, 39 (ready a tick early: d rounds up)


def test_a_failing_background_prediction_stops_the_arm_and_propagates():
    class Failing(LoopPolicy):
        def predict_chunk(self, history):
            if self.predictions:
                raise RuntimeError("inference crashed")
            return super().predict_chunk(history)

    arm = FakeArm(lambda: 0.0)
    limits = SafetyLimits(workspace_min=(-1, -1, 0), workspace_max=(1, 1, 1), stale_frame_timeout_s=60.0,
                          sync_tolerance_s=60.0)
    import time

    clock = time.monotonic
    arm.clock = clock
    loop = ControlLoop(arm, {"agentview": FakeCamera(clock)}, Failing(FakeClock(), 0.0), SafetyFilter(limits),
                       rate_hz=200.0, max_steps=40, inference=InferenceSettings("async"))
    with pytest.raises(RuntimeError, match="inference crashed"):
        loop.run()  # real background thread
    assert arm.stops == 1 and 1 <= len(arm.commands) < 40 and loop.actions.executor is None


def test_deploy_takes_a_checkpoint_or_an_onnx_file(capsys):
    deploy = load_script("deploy")
    args = deploy.parse_args(["--onnx", "pick.onnx", "--config", "robot.yaml"])
    assert args.onnx == "pick.onnx" and args.checkpoint is None
    assert deploy.parse_args(["--checkpoint", "runs/pick", "--config", "robot.yaml"]).onnx is None
    for argv in (["--onnx", "pick.onnx", "--checkpoint", "runs/pick", "--config", "robot.yaml"], ["--config", "r.yaml"]):
        with pytest.raises(SystemExit):
            deploy.parse_args(argv)
    assert "--checkpoint" in capsys.readouterr().err
    assert deploy.parse_args(["--checkpoint", "runs/pick", "--config", "robot.yaml", "--compile"]).compile
    with pytest.raises(SystemExit, match="--compile: .*onnxruntime"):
        deploy.main(["--onnx", "pick.onnx", "--config", "robot.yaml", "--compile"])


def test_warm_up_predicts_once_commands_nothing_and_resets_the_policy():
    clock = FakeClock()
    policy = LoopPolicy(clock, latency=0.37)
    arm = FakeArm(clock)
    limits = SafetyLimits(workspace_min=(-1, -1, 0), workspace_max=(1, 1, 1), stale_frame_timeout_s=5.0,
                          sync_tolerance_s=1.0)
    loop = ControlLoop(arm, {"agentview": FakeCamera(clock)}, policy, SafetyFilter(limits), rate_hz=5.0,
                       max_steps=8, clock=clock, sleep=clock.sleep)
    assert loop.warm_up() == pytest.approx(0.37)  # the one prediction's seconds, on the loop's clock
    assert policy.predictions == 1 and policy.history == [] and arm.commands == [] and arm.stops == 0
    assert loop.run().steps == 8 and policy.predictions == 2  # the episode starts from a fresh history
