"""The RAVEN inference path as an ONNX graph, and a policy that runs it with onnxruntime.

:func:`export_onnx` wraps a trained :class:`~raven.model.RavenModel` from the outside in :class:`RavenInference`
(encode the observation history, integrate the flow with the noise given as an input, unnormalize, map to absolute
world-frame targets), exports it with ``torch.onnx.export(..., dynamo=True)``, runs the file with onnxruntime on the
example observations and refuses the file unless it equals eager PyTorch within ``atol`` (1e-4 by default). The
configuration travels inside the file (metadata ``raven_config``), so :func:`load_onnx_policy` needs nothing else:
``deploy.py --onnx model.onnx`` runs it behind the same :class:`~raven.policy.RavenPolicy` interface (crop, history,
action queue, asynchronous ``observe`` / ``predict_chunk``).

Graph inputs, batch of one, ``To`` observation steps, in this order (:func:`input_names`): per camera (the config's
order) ``<cam>.rgb`` uint8 ``(1, To, 3, h, w)``, ``<cam>.intrinsics`` ``(1, To, 3, 3)``, ``<cam>.extrinsics``
``(1, To, 4, 4)``, ``<cam>.distortion`` ``(1, To, 4)``; per robot ``<arm>.eef_pos`` ``(1, To, 3)``,
``<arm>.eef_quat_wxyz`` ``(1, To, 4)``, ``<arm>.gripper`` ``(1, To, G)`` (geometry float64, as
:meth:`RavenPolicy.history_batch <raven.policy.RavenPolicy.history_batch>` gives it); ``noise`` ``(1, A, Ta, 10)``
in the model's dtype. Outputs per robot: ``<arm>.target_pos`` ``(1, Ta, 3)``, ``<arm>.target_quat_wxyz``
``(1, Ta, 4)``, ``<arm>.target_gripper`` ``(1, Ta, 1)`` (the action's ``gripper``).

What is refused (:class:`ExportError`, before or instead of writing a file): networks other than ``RavenModel``
(the Diffusion Policy baseline and other registered policies), models not in float32/float64, a batch other than
one, a graph the exporter cannot trace (the message carries the exporter's first line), and a graph whose outputs
differ from eager by more than ``atol``.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from raven.actions import relative_to_absolute
from raven.atomic import commit_temp_file
from raven.config import Config
from raven.flow import time_schedule

__all__ = ["ExportError", "OnnxRavenModel", "RavenInference", "export_onnx", "exportable_geometry", "flatten_history",
           "input_names", "load_onnx_policy", "output_names", "polar_rotation_newton"]

CAMERA_FIELDS = ("rgb", "intrinsics", "extrinsics", "distortion")
ROBOT_FIELDS = ("eef_pos", "eef_quat_wxyz", "gripper")
OUTPUT_FIELDS = ("target_pos", "target_quat_wxyz", "gripper")  # the action dict's keys
OUTPUT_NAMES = ("target_pos", "target_quat_wxyz", "target_gripper")  # in the graph (names are unique there)
METADATA_KEY = "raven_config"


class ExportError(RuntimeError):
    """The model or its graph cannot be exported (the message says what and why)."""


def input_names(config: Config) -> list[str]:
    """The graph's input names in order (see the module docstring)."""
    mc = config.model
    names = [f"{c}.{f}" for c in mc.cameras for f in CAMERA_FIELDS]
    names += [f"{r}.{f}" for r in mc.robots for f in ROBOT_FIELDS]
    return names + ["noise"]


def output_names(config: Config) -> list[str]:
    """The graph's output names in order."""
    return [f"{r}.{f}" for r in config.model.robots for f in OUTPUT_NAMES]


def flatten_history(history: Mapping[str, Any], config: Config) -> list[Tensor]:
    """A history batch (:meth:`RavenPolicy.history_batch`) as the graph's inputs, without ``noise``.

    Raises:
        ExportError: a missing camera, robot or field, or a batch other than one.
    """
    mc = config.model
    flat = []
    for group, names, fields in (("cameras", mc.cameras, CAMERA_FIELDS), ("robots", mc.robots, ROBOT_FIELDS)):
        for n in names:
            for f in fields:
                try:
                    x = history[group][n][f]
                except (KeyError, TypeError):
                    raise ExportError(f"history[{group!r}][{n!r}][{f!r}]: missing (expected the RAVEN history batch)") from None
                if not isinstance(x, Tensor) or x.ndim < 2 or x.shape[0] != 1:
                    raise ExportError(f"history[{group!r}][{n!r}][{f!r}]: expected a tensor (1, To, ...), got "
                                      f"{tuple(getattr(x, 'shape', ()))}")
                flat.append(x)
    return flat


def polar_rotation_newton(M: Tensor, iterations: int = 4) -> Tensor:
    """The orthogonal polar factor of nearly orthonormal ``(..., 3, 3)`` matrices by Newton-Schulz iterations,
    ``X <- X (3 I - X^T X) / 2``: matrix products only, so it exports to ONNX (which has no SVD).

    For a matrix within a few percent of a rotation (camera extrinsics from a calibration are within float
    precision) it equals :func:`geotok.groups.project_to_so3`, the SVD projection, to float precision after four
    iterations (the error squares at each); the export's comparison with eager would catch any other case.
    """
    eye = torch.eye(3, dtype=M.dtype, device=M.device)
    x = M
    for _ in range(iterations):
        x = 0.5 * x @ (3.0 * eye - x.transpose(-1, -2) @ x)
    return x


@contextlib.contextmanager
def exportable_geometry() -> Iterator[None]:
    """While tracing, :func:`geotok.groups.project_to_so3` (an SVD, which ONNX lacks) is
    :func:`polar_rotation_newton` (:mod:`raven.observation` looks it up at call time)."""
    import geotok.groups as groups

    original = groups.project_to_so3
    groups.project_to_so3 = polar_rotation_newton
    try:
        yield
    finally:
        groups.project_to_so3 = original


class RavenInference(nn.Module):
    """``RavenModel`` inference with the noise as an input, on flat tensors (what is exported).

    The flow is integrated with the model's own schedule (``config.flow``), the decoder's cross-attention keys and
    values of the scene computed once (as ``RavenModel.sample``).
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        from raven.model import RavenModel

        if not isinstance(model, RavenModel):
            raise ExportError(f"model: only RavenModel's inference path can be exported to ONNX here, got "
                              f"{type(model).__name__} (the baselines run in PyTorch)")
        self.model = model
        self.config: Config = model.config
        fc = self.config.flow
        t0, dt = time_schedule(fc.num_steps, fc.schedule, fc.exp_scale, dtype=torch.float64)
        self.steps = [(float(a), float(b)) for a, b in zip(t0, dt)]

    def unflatten(self, flat: Sequence[Tensor]) -> dict[str, Any]:
        mc = self.config.model
        it = iter(flat)
        cams = {c: {f: next(it) for f in CAMERA_FIELDS} for c in mc.cameras}
        robots = {r: {f: next(it) for f in ROBOT_FIELDS} for r in mc.robots}
        return {"cameras": cams, "robots": robots}

    def forward(self, *inputs: Tensor) -> tuple[Tensor, ...]:
        *flat, noise = inputs
        m = self.model
        obs = m.prepare_observation(self.unflatten(flat))  # validated once (at tracing), typed
        scene = m.encode(obs)
        pose = m.current_eef_pose(obs)
        context = m.decoder.prepare(pose, scene, cache_memory=True)
        x = noise.to(m.dtype)
        for t0, dt in self.steps:
            t = torch.full((x.shape[0],), t0, dtype=x.dtype, device=x.device)
            x = x + dt * m.decoder.velocity(x, t, context)
        rel = m.normalizer.unnormalize_actions(x)
        out = []
        for a in range(len(m.robots)):
            pos, quat, grip = relative_to_absolute(pose[:, a], rel[:, a])
            out += [pos, quat, grip]
        return tuple(out)


def _ort_session(path: str | os.PathLike[str], threads: int | None = None) -> Any:
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise ImportError("onnxruntime is needed to run an exported policy: pip install -e '.[deploy]'") from exc
    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def _run(session: Any, names: Sequence[str], inputs: Sequence[Tensor]) -> list[np.ndarray]:
    feed = {n: x.detach().cpu().numpy() for n, x in zip(names, inputs)}
    return session.run(None, feed)


def export_onnx(
    model: nn.Module,
    path: str | os.PathLike[str],
    histories: Sequence[Mapping[str, Any]],
    *,
    atol: float = 1e-4,
    seed: int = 0,
    opset: int | None = None,
) -> dict[str, float]:
    """Export ``model``'s inference path to ``path`` (written atomically) and check it against eager.

    Args:
        model: a trained :class:`~raven.model.RavenModel` (on the CPU).
        path: the ``.onnx`` file.
        histories: recorded history batches (:meth:`RavenPolicy.history_batch`); the first one traces the graph,
            all are compared.
        atol: largest accepted absolute difference between onnxruntime's and eager PyTorch's outputs.
        seed: of the noise used for the comparison.
        opset: ONNX opset (default: the exporter's).

    Returns:
        ``{"max_abs_diff": ..., "observations": n}``.

    Raises:
        ExportError: what cannot be exported (see the module docstring) or a mismatch beyond ``atol``.
    """
    if not histories:
        raise ExportError("histories: expected at least one recorded history batch")
    wrapper = RavenInference(model).eval()
    if model.dtype not in (torch.float32, torch.float64):
        raise ExportError(f"model: expected float32 or float64 weights, got {model.dtype}")
    if any(p.device.type != "cpu" for p in model.parameters()):
        raise ExportError("model: export from the CPU (model.cpu())")
    config = wrapper.config
    names = input_names(config)
    gen = torch.Generator().manual_seed(seed)
    shape = model.noise_shape(1)
    cases = [(flatten_history(h, config), torch.randn(shape, generator=gen, dtype=model.dtype)) for h in histories]
    example = tuple(cases[0][0]) + (cases[0][1],)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        try:
            with torch.no_grad(), exportable_geometry():
                program = torch.onnx.export(wrapper, example, input_names=names, output_names=output_names(config),
                                            dynamo=True, opset_version=opset, external_data=False, verbose=False)
        except ExportError:
            raise
        except Exception as exc:  # the exporter's errors are long: keep the first line, chain the rest
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ExportError(f"torch.onnx.export could not export RavenModel's inference path: {first}") from exc
        program.model.metadata_props[METADATA_KEY] = config.to_json()
        program.save(tmp)
        session = _ort_session(tmp)
        worst = 0.0
        with torch.inference_mode():
            for flat, noise in cases:
                eager = [t.detach().cpu().numpy() for t in wrapper(*flat, noise)]
                onnx_out = _run(session, names, list(flat) + [noise])
                for e, o in zip(eager, onnx_out):
                    worst = max(worst, float(np.abs(e - o).max()))
        if not worst <= atol:
            raise ExportError(f"the exported graph differs from eager PyTorch by {worst:.3g} > atol = {atol:g}; "
                              "nothing was written")
        commit_temp_file(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return {"max_abs_diff": worst, "observations": float(len(cases))}


class OnnxRavenModel(nn.Module):
    """An exported RAVEN graph behind ``RavenModel.predict_absolute`` (what :class:`~raven.policy.RavenPolicy`
    calls), run by onnxruntime on the CPU.

    Args:
        path: the ``.onnx`` file written by :func:`export_onnx`.
        threads: onnxruntime intra-op threads (``None``: its default).
    """

    def __init__(self, path: str | os.PathLike[str], *, threads: int | None = None) -> None:
        super().__init__()
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"path: no ONNX file at {str(path)!r}")
        self.session = _ort_session(path, threads)
        meta = self.session.get_modelmeta().custom_metadata_map
        if METADATA_KEY not in meta:
            raise ValueError(f"path: {str(path)!r} has no {METADATA_KEY!r} metadata; export it with raven.export")
        self.config = Config.from_json(meta[METADATA_KEY])
        self.names = input_names(self.config)
        expected = [i.name for i in self.session.get_inputs()]
        if expected != self.names:
            raise ValueError(f"path: the graph's inputs {expected} are not those of its config {self.names}")
        noise = self.session.get_inputs()[-1]
        self.noise_dtype = torch.float64 if "double" in noise.type else torch.float32
        mc = self.config.model
        self.noise_size = (1, len(mc.robots), mc.horizon, 10)

    def predict_absolute(self, obs: Mapping[str, Any], noise: Tensor | None = None,
                         generator: torch.Generator | None = None) -> dict[str, dict[str, Tensor]]:
        """As ``RavenModel.predict_absolute`` for a batch of one."""
        flat = flatten_history(obs, self.config)
        if noise is None:
            noise = torch.randn(self.noise_size, generator=generator, dtype=self.noise_dtype)
        out = _run(self.session, self.names, flat + [noise.to(self.noise_dtype).cpu()])
        it = iter(out)
        return {r: {f: torch.from_numpy(next(it)) for f in OUTPUT_FIELDS} for r in self.config.model.robots}


def load_onnx_policy(path: str | os.PathLike[str], *, n_action_steps: int | None = None, threads: int | None = None,
                     generator: torch.Generator | None = None) -> Any:
    """A :class:`~raven.policy.RavenPolicy` running an exported graph (the config comes from the file)."""
    from raven.policy import RavenPolicy

    model = OnnxRavenModel(path, threads=threads)
    return RavenPolicy(model, model.config, device="cpu", n_action_steps=n_action_steps, generator=generator)
