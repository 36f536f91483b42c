r"""Group actions and :func:`assert_equivariant`: check :math:`f(g \cdot x) = g \cdot f(x)`.

An *action* says how a group element ``g`` transforms one input or output: any callable
``(g, x) -> g.x``. The built-in ones are

================================  =========================================================
:data:`invariant`                 ``x`` unchanged (canonical features, scalars, masks)
:data:`rotate_vectors`            ``R_g v`` on tensors ``(..., 3)``
:data:`transform_points`          ``R_g x + t_g`` on tensors ``(..., 3)``
:data:`left_multiply_poses`       ``g @ P`` on :class:`~geotok.groups.SE3` poses
:data:`transform_tokens`          ``tokens.transform(g)`` on GeometricTokens: poses become
                                  ``g @ poses``, canonical features unchanged
:func:`by_representation`         ``rep.apply(g, x)`` for a FeatureType, a Representation or
                                  anything with ``.apply``
================================  =========================================================

Anywhere an action is expected you may also pass ``None`` (invariant), one of the strings
``"invariant"``, ``"vectors"``, ``"points"``, ``"poses"``, ``"tokens"``, a representation or
feature type (anything with ``.apply`` and ``.dim``), or your own callable ``(g, x) -> x``.
A tuple/list (or dict) of actions acts element-wise on a tuple/list (or dict) output.

Batch alignment: the batch dimensions of ``g`` align with the *leading* dimensions of each input
(``g`` of shape ``(B,)`` acts on ``x`` of shape ``(B, N, 3)`` with one element per ``b``); ``g`` of
shape ``()`` acts on everything.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import torch
from torch import Tensor

from geotok.groups.se3 import SE3
from geotok.testing.tolerances import Tolerance, default_tolerance

__all__ = [
    "DEFAULT_SAMPLE_KINDS",
    "GroupAction",
    "invariant",
    "rotate_vectors",
    "transform_points",
    "left_multiply_poses",
    "transform_tokens",
    "by_representation",
    "as_action",
    "LeafError",
    "EquivarianceReport",
    "check_equivariance",
    "assert_equivariant",
    "assert_invariant",
    "DeclaresFeatureTypes",
    "declared_action",
    "infer_actions",
]

ActionSpec = Any  # GroupAction | callable | str | None | representation | tuple/list/dict of those


# ----------------------------------------------------------------------------------------------
# actions
# ----------------------------------------------------------------------------------------------


class GroupAction:
    """A named action ``(g, x) -> g.x``.

    Args:
        fn: the action.
        name: a short name used in reports and error messages.
    """

    __slots__ = ("fn", "name")

    def __init__(self, fn: Callable[[Any, Any], Any], name: str) -> None:
        if not callable(fn):
            raise TypeError(f"fn: expected a callable (g, x) -> x, got {type(fn).__name__}")
        self.fn = fn
        self.name = str(name)

    def __call__(self, g: Any, x: Any) -> Any:
        return self.fn(g, x)

    def __repr__(self) -> str:
        return f"GroupAction({self.name})"


def _align(g: Any, batch_ndim: int, what: str) -> Any:
    """Reshape ``g`` so its batch dims align with the leading ``batch_ndim`` dims of an input."""
    if isinstance(g, SE3):
        if g.ndim > batch_ndim:
            raise ValueError(
                f"g has batch shape {tuple(g.shape)} ({g.ndim} dims) but the {what} has only "
                f"{batch_ndim} batch dimension(s)"
            )
        return g.reshape(tuple(g.shape) + (1,) * (batch_ndim - g.ndim))
    if isinstance(g, Tensor):
        if g.ndim > batch_ndim:
            raise ValueError(
                f"g has shape {tuple(g.shape)} ({g.ndim} dims) but the {what} has only {batch_ndim} batch dimension(s)"
            )
        return g.reshape(tuple(g.shape) + (1,) * (batch_ndim - g.ndim))
    return g


def _require_se3(g: Any, action: str) -> SE3:
    if not isinstance(g, SE3):
        raise TypeError(f"the {action} action needs g to be a geotok.groups.SE3, got {type(g).__name__}")
    return g


def _require_vectors(x: Any, action: str) -> Tensor:
    if not isinstance(x, Tensor) or x.ndim == 0 or x.shape[-1] != 3:
        shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise ValueError(f"the {action} action needs a tensor of shape (..., 3), got {shape}")
    return x


def _rotate_vectors(g: Any, x: Any) -> Tensor:
    g = _require_se3(g, "rotate_vectors")
    x = _require_vectors(x, "rotate_vectors")
    ga = _align(g, x.ndim - 1, "vectors").to(dtype=x.dtype, device=x.device)
    return ga.transform_vectors(x)


def _transform_points(g: Any, x: Any) -> Tensor:
    g = _require_se3(g, "transform_points")
    x = _require_vectors(x, "transform_points")
    ga = _align(g, x.ndim - 1, "points").to(dtype=x.dtype, device=x.device)
    return ga.transform_points(x)


def _left_multiply_poses(g: Any, poses: Any) -> SE3:
    g = _require_se3(g, "left_multiply_poses")
    if not isinstance(poses, SE3):
        raise TypeError(f"the left_multiply_poses action needs an SE3 input, got {type(poses).__name__}")
    ga = _align(g, poses.ndim, "poses").to(dtype=poses.dtype, device=poses.device)
    return ga @ poses


def _transform_tokens(g: Any, tokens: Any) -> Any:
    if not hasattr(tokens, "transform") or not hasattr(tokens, "poses"):
        raise TypeError(
            f"the transform_tokens action needs GeometricTokens (with .poses and .transform(g)), got {type(tokens).__name__}"
        )
    g = _require_se3(g, "transform_tokens")
    ga = _align(g, tokens.poses.ndim - 1, "tokens")
    return tokens.transform(ga)


def _invariant(g: Any, x: Any) -> Any:
    return x


invariant = GroupAction(_invariant, "invariant")
"""The trivial action: ``x`` is returned unchanged."""

rotate_vectors = GroupAction(_rotate_vectors, "rotate_vectors")
"""``R_g v`` on tensors of shape ``(..., 3)`` (directions, velocities, normals)."""

transform_points = GroupAction(_transform_points, "transform_points")
"""``R_g x + t_g`` on tensors of shape ``(..., 3)`` (positions in the world frame)."""

left_multiply_poses = GroupAction(_left_multiply_poses, "left_multiply_poses")
"""``g @ P`` on :class:`~geotok.groups.SE3` poses (frame-to-world transforms)."""

transform_tokens = GroupAction(_transform_tokens, "transform_tokens")
"""``tokens.transform(g)`` on :class:`~geotok.tokens.GeometricTokens`: poses ``g @ P``, features unchanged."""


def by_representation(rep: Any) -> GroupAction:
    """The action ``rep.apply(g, x)`` of a representation on tensors of shape ``(..., rep.dim)``.

    Args:
        rep: a :class:`~geotok.features.FeatureType`, a :class:`~geotok.groups.reps.Representation`
            or any object with ``.apply(g, x)`` (and optionally ``.dim``).

    Returns:
        A :class:`GroupAction`.
    """
    if not hasattr(rep, "apply") or not callable(rep.apply):
        raise TypeError(f"rep: expected an object with an .apply(g, x) method, got {type(rep).__name__}")
    name = f"by_representation({rep})"

    def act(g: Any, x: Any) -> Any:
        if not isinstance(x, Tensor):
            raise TypeError(f"{name} acts on tensors, got {type(x).__name__}")
        return rep.apply(_align(g, x.ndim - 1, "features"), x)

    return GroupAction(act, name)


_NAMED = {
    "invariant": invariant,
    "vectors": rotate_vectors,
    "rotate_vectors": rotate_vectors,
    "points": transform_points,
    "transform_points": transform_points,
    "poses": left_multiply_poses,
    "left_multiply_poses": left_multiply_poses,
    "tokens": transform_tokens,
    "transform_tokens": transform_tokens,
}


def as_action(spec: ActionSpec) -> GroupAction:
    """Turn an action specification into a :class:`GroupAction`.

    Args:
        spec: a :class:`GroupAction`; ``None`` (invariant); one of ``"invariant"``, ``"vectors"``,
            ``"points"``, ``"poses"``, ``"tokens"``; an object with ``.apply`` and ``.dim`` (a
            representation or feature type); or a callable ``(g, x) -> x``.

    Raises:
        ValueError: for an unknown string.
        TypeError: for anything else.
    """
    if isinstance(spec, GroupAction):
        return spec
    if spec is None:
        return invariant
    if isinstance(spec, str):
        if spec not in _NAMED:
            raise ValueError(f"unknown action {spec!r}; expected one of {sorted(_NAMED)}")
        return _NAMED[spec]
    if hasattr(spec, "apply") and hasattr(spec, "dim") and not isinstance(spec, torch.nn.Module):
        return by_representation(spec)
    if callable(spec):
        return GroupAction(spec, getattr(spec, "__name__", type(spec).__name__))
    raise TypeError(
        "action: expected a GroupAction, None, a name such as 'points', a representation or a callable "
        f"(g, x) -> x, got {type(spec).__name__}"
    )


def _act(spec: ActionSpec, g: Any, x: Any) -> Any:
    """Apply a (possibly structured) action specification to ``x``."""
    if isinstance(spec, (tuple, list)) and isinstance(x, (tuple, list)):
        if len(spec) != len(x):
            raise ValueError(f"got {len(spec)} actions for a {type(x).__name__} of {len(x)} elements")
        return type(x)(_act(s, g, xi) for s, xi in zip(spec, x))
    if isinstance(spec, Mapping) and isinstance(x, Mapping):
        missing = set(x) - set(spec)
        if missing:
            raise ValueError(f"no action given for output key(s) {sorted(map(str, missing))}")
        return {k: _act(spec[k], g, v) for k, v in x.items()}
    return as_action(spec)(g, x)


# ----------------------------------------------------------------------------------------------
# actions inferred from declared feature types
# ----------------------------------------------------------------------------------------------


class DeclaresFeatureTypes(Protocol):
    """What a module declares so that :func:`assert_equivariant` can infer its actions.

    ``input_types`` has one entry per positional input, ``output_types`` describes the output
    (a tuple/list/dict for a structured output). An entry is a :class:`~geotok.FeatureType`
    (or anything with ``.apply`` and ``.dim``), ``None`` (invariant) or an action. What it means
    depends on the value it meets (see :func:`declared_action`): tokens of that type (their poses
    move, canonical features stay), or a plain tensor of world-frame features of that type.
    The layers of :mod:`geotok.nn` and :class:`geotok.interop.e3nn.E3nnTokenLayer` implement it.
    """

    @property
    def input_types(self) -> Sequence[Any]: ...

    @property
    def output_types(self) -> Any: ...


def _declared(t: Any, g: Any, x: Any) -> Any:
    if isinstance(t, (tuple, list)) and isinstance(x, (tuple, list)):
        if len(t) != len(x):
            raise ValueError(f"declared types {t!r} do not match a {type(x).__name__} of {len(x)} elements")
        return type(x)(_declared(ti, g, xi) for ti, xi in zip(t, x))
    if isinstance(t, Mapping) and isinstance(x, Mapping):
        return {k: _declared(t.get(k), g, v) for k, v in x.items()}
    if _is_tokens(x):
        return _transform_tokens(g, x)
    if isinstance(x, SE3):
        return _left_multiply_poses(g, x)
    if isinstance(x, Tensor) and not x.is_floating_point():
        return x  # masks, indices
    if isinstance(t, (GroupAction, str)) or t is None or callable(t) and not hasattr(t, "apply"):
        return as_action(t)(g, x)
    return by_representation(t)(g, x)


def declared_action(feature_type: Any) -> GroupAction:
    """The action a declared type stands for, chosen by the value it acts on.

    * :class:`~geotok.GeometricTokens`: ``tokens.transform(g)`` (the canonical features of any
      type are invariant; the poses move);
    * :class:`~geotok.groups.SE3`: ``g @ P``;
    * a bool or integer tensor (a mask, indices): unchanged;
    * a floating tensor: world-frame features of ``feature_type`` (``rho(g) x``); ``None`` leaves
      it unchanged and a string or :class:`GroupAction` is used as given (:func:`as_action`);
    * a tuple/list/dict: element by element against a tuple/list/dict of types.
    """
    return GroupAction(lambda g, x: _declared(feature_type, g, x), f"declared({feature_type})")


def infer_actions(fn: Any, num_inputs: int) -> tuple[list[GroupAction], GroupAction]:
    """Input and output actions of a module that declares ``input_types`` and ``output_types``.

    Raises:
        TypeError: ``fn`` declares neither (pass the actions explicitly).
        ValueError: it is called with more inputs than it declares.
    """
    if not (hasattr(fn, "input_types") and hasattr(fn, "output_types")):
        raise TypeError(
            f"fn: expected a module that declares input_types and output_types (geotok.nn layers do), got "
            f"{type(fn).__name__}; pass input_actions and output_actions"
        )
    types_in = tuple(fn.input_types)
    if num_inputs > len(types_in):
        raise ValueError(f"inputs: {type(fn).__name__} declares {len(types_in)} input type(s), got {num_inputs} input(s)")
    return [declared_action(t) for t in types_in[:num_inputs]], declared_action(fn.output_types)


# ----------------------------------------------------------------------------------------------
# dtype helpers and leaves
# ----------------------------------------------------------------------------------------------


def _is_tokens(x: Any) -> bool:
    return hasattr(x, "features") and hasattr(x, "poses") and hasattr(x, "transform") and hasattr(x, "to")


def _to_dtype(x: Any, dtype: torch.dtype) -> Any:
    """Cast every floating tensor leaf of ``x`` to ``dtype``."""
    if isinstance(x, Tensor):
        return x.to(dtype) if x.is_floating_point() else x
    if isinstance(x, SE3):
        return x.to(dtype=dtype)
    if _is_tokens(x):
        return x.to(dtype=dtype)
    if isinstance(x, tuple):
        return tuple(_to_dtype(v, dtype) for v in x)
    if isinstance(x, list):
        return [_to_dtype(v, dtype) for v in x]
    if isinstance(x, Mapping):
        return {k: _to_dtype(v, dtype) for k, v in x.items()}
    return x


def _cast_like(x: Any, ref: Any) -> Any:
    """Cast the floating leaves of ``x`` to the dtypes of the matching leaves of ``ref``."""
    if isinstance(ref, Tensor) and isinstance(x, Tensor):
        return x.to(ref.dtype) if ref.is_floating_point() and x.is_floating_point() else x
    if isinstance(ref, SE3) and isinstance(x, SE3):
        return x.to(dtype=ref.dtype)
    if _is_tokens(ref) and _is_tokens(x):
        return x.to(dtype=ref.dtype)
    if isinstance(ref, (tuple, list)) and isinstance(x, (tuple, list)) and len(ref) == len(x):
        return type(x)(_cast_like(a, b) for a, b in zip(x, ref))
    if isinstance(ref, Mapping) and isinstance(x, Mapping):
        return {k: _cast_like(v, ref[k]) if k in ref else v for k, v in x.items()}
    return x


def _first_device(x: Any) -> torch.device | None:
    if isinstance(x, Tensor):
        return x.device
    if isinstance(x, SE3):
        return x.device
    if _is_tokens(x):
        return x.features.device
    if isinstance(x, (tuple, list)):
        for v in x:
            d = _first_device(v)
            if d is not None:
                return d
    if isinstance(x, Mapping):
        for v in x.values():
            d = _first_device(v)
            if d is not None:
                return d
    return None


def _leaves(x: Any, path: str) -> list[tuple[str, Tensor]]:
    """The comparable tensor leaves of an output, with readable paths."""
    if isinstance(x, Tensor):
        return [(path, x)]
    if isinstance(x, SE3):
        return [(f"{path}.rotation", x.rotation), (f"{path}.translation", x.translation)]
    if _is_tokens(x):
        mask = getattr(x, "mask", None)
        feats, R, t = x.features, x.poses.rotation, x.poses.translation
        out: list[tuple[str, Tensor]] = []
        if mask is not None:
            out.append((f"{path}.mask", mask))
            # only valid tokens are compared: padded tokens carry no meaning
            feats, R, t = feats[mask], R[mask], t[mask]
        return out + [
            (f"{path}.features", feats),
            (f"{path}.poses.rotation", R),
            (f"{path}.poses.translation", t),
        ]
    if isinstance(x, (tuple, list)):
        res: list[tuple[str, Tensor]] = []
        for i, v in enumerate(x):
            res += _leaves(v, f"{path}[{i}]")
        return res
    if isinstance(x, Mapping):
        res = []
        for k, v in x.items():
            res += _leaves(v, f"{path}[{k!r}]")
        return res
    if x is None:
        return []
    if isinstance(x, (bool, int, float)):
        return [(path, torch.tensor(x, dtype=torch.float64))]
    raise TypeError(f"cannot compare an output of type {type(x).__name__} at {path}")


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LeafError:
    """The error of one output leaf for one group element.

    Attributes:
        path: where the leaf sits in the output, e.g. ``out[0].features``.
        sample: index of the group element.
        max_abs: ``max |f(g.x) - g.f(x)|`` (``inf`` for non-finite values or a shape mismatch).
        scale: ``max |g.f(x)|``, the output scale the relative tolerance refers to.
        max_rel: ``max_abs / scale`` (``max_abs`` when the scale is 0).
        tolerance: the :class:`~geotok.testing.tolerances.Tolerance` used.
        bound: ``tolerance.atol + tolerance.rtol * scale``.
        passed: ``max_abs <= bound``.
        dtype: dtype of the leaf of ``f(g.x)``.
        shape: shape of the leaf.
        index: index of the largest error (``None`` if not applicable).
        note: extra information (non-finite values, shape mismatch).
    """

    path: str
    sample: int
    max_abs: float
    scale: float
    max_rel: float
    tolerance: Tolerance
    bound: float
    passed: bool
    dtype: torch.dtype
    shape: tuple[int, ...]
    index: tuple[int, ...] | None = None
    note: str = ""

    def describe(self) -> str:
        """A one-line description."""
        where = f" at index {self.index}" if self.index is not None else ""
        note = f" ({self.note})" if self.note else ""
        return (
            f"{self.path} [sample {self.sample}, {str(self.dtype).replace('torch.', '')}, shape {self.shape}]: "
            f"max abs error {self.max_abs:.3e}{where}, relative {self.max_rel:.3e} (scale {self.scale:.3e}), "
            f"allowed {self.bound:.3e} = atol {self.tolerance.atol:.1e} + rtol {self.tolerance.rtol:.1e} * scale{note}"
        )


@dataclass
class EquivarianceReport:
    """Errors of an equivariance check: one :class:`LeafError` per output leaf and group element.

    Attributes:
        errors: all leaf errors, sample by sample.
        n_samples: the number of group elements tried.
        samples: a short description of each group element (rotation angle, ``|t|``).
    """

    errors: list[LeafError] = field(default_factory=list)
    n_samples: int = 0
    samples: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        """Whether every leaf of every sample is within tolerance."""
        return all(e.passed for e in self.errors)

    @property
    def failures(self) -> list[LeafError]:
        """The leaf errors beyond tolerance."""
        return [e for e in self.errors if not e.passed]

    @property
    def max_abs_error(self) -> float:
        """The largest absolute error over all leaves and samples."""
        return max((e.max_abs for e in self.errors), default=0.0)

    @property
    def max_rel_error(self) -> float:
        """The largest scale-relative error over all leaves and samples."""
        return max((e.max_rel for e in self.errors), default=0.0)

    @property
    def worst(self) -> LeafError | None:
        """The leaf error closest to (or furthest beyond) its bound."""
        if not self.errors:
            return None
        return max(self.errors, key=lambda e: e.max_abs / e.bound if e.bound > 0 else (math.inf if e.max_abs > 0 else 0.0))

    def by_leaf(self) -> dict[str, float]:
        """Maximum absolute error per leaf path over the samples."""
        out: dict[str, float] = {}
        for e in self.errors:
            out[e.path] = max(out.get(e.path, 0.0), e.max_abs)
        return out

    def __str__(self) -> str:
        status = "passed" if self.passed else f"FAILED ({len(self.failures)} of {len(self.errors)} leaf checks)"
        lines = [f"equivariance check {status}: {self.n_samples} group element(s), max abs error {self.max_abs_error:.3e}"]
        shown = self.failures or ([self.worst] if self.worst is not None else [])
        for e in shown[:8]:
            lines.append("  " + e.describe())
            if 0 <= e.sample < len(self.samples):
                lines.append(f"    g = {self.samples[e.sample]}")
        if len(shown) > 8:
            lines.append(f"  ... and {len(shown) - 8} more")
        return "\n".join(lines)


def _compare(path: str, got: Tensor, want: Tensor, sample: int, atol: float | None, rtol: float | None) -> LeafError:
    tol = default_tolerance(got.dtype, atol, rtol)
    shape = tuple(got.shape)
    if tuple(got.shape) != tuple(want.shape):
        return LeafError(path, sample, math.inf, 0.0, math.inf, tol, tol.atol, False, got.dtype, shape,
                         note=f"shape mismatch: f(g.x) has {shape}, g.f(x) has {tuple(want.shape)}")  # fmt: skip
    if got.numel() == 0:
        return LeafError(path, sample, 0.0, 0.0, 0.0, tol, tol.atol, True, got.dtype, shape)
    if not got.is_floating_point() and not want.is_floating_point():
        diff = (got != want).to(torch.float64)
        scale = 1.0
        tol = Tolerance(0.0, 0.0)
    else:
        a = got.detach().to(torch.float64)
        b = want.detach().to(torch.float64).to(a.device)
        if not (bool(torch.isfinite(a).all()) and bool(torch.isfinite(b).all())):
            bad = "f(g.x)" if not bool(torch.isfinite(a).all()) else "g.f(x)"
            return LeafError(path, sample, math.inf, math.nan, math.inf, tol, tol.bound(0.0), False, got.dtype, shape,
                             note=f"non-finite values in {bad}")  # fmt: skip
        diff = (a - b).abs()
        scale = float(b.abs().max())
    flat = int(diff.reshape(-1).argmax())
    max_abs = float(diff.reshape(-1)[flat])
    index = tuple(int(i) for i in torch.unravel_index(torch.tensor(flat), diff.shape)) if diff.ndim else None
    bound = tol.bound(scale)
    rel = max_abs / scale if scale > 0 else max_abs
    return LeafError(path, sample, max_abs, scale, rel, tol, bound, max_abs <= bound, got.dtype, shape, index)


def _describe_g(g: Any) -> str:
    if isinstance(g, SE3):
        from geotok.groups.so3 import so3_log

        ang = torch.linalg.vector_norm(so3_log(g.rotation.detach().to(torch.float64)), dim=-1)
        tn = torch.linalg.vector_norm(g.translation.detach().to(torch.float64), dim=-1)
        return (
            f"SE3 of shape {tuple(g.shape)}: rotation angle(s) in [{float(ang.min()):.6g}, {float(ang.max()):.6g}], "
            f"|t| in [{float(tn.min()):.4g}, {float(tn.max()):.4g}]"
        )
    if isinstance(g, Tensor):
        return f"tensor of shape {tuple(g.shape)}, values in [{float(g.min()):.6g}, {float(g.max()):.6g}]"
    return type(g).__name__


# ----------------------------------------------------------------------------------------------
# checks
# ----------------------------------------------------------------------------------------------


#: rotation kinds of the default draws of :func:`assert_equivariant`, cycled through sample by sample
DEFAULT_SAMPLE_KINDS = ("haar", "near_pi", "near_identity")


def _default_element(kind: str, shape: tuple[int, ...], gen: torch.Generator, translation_scale: float) -> SE3:
    """One float64 SE3 of batch shape ``shape``: Haar, or an angle within ``1e-9 .. 1e-3`` of pi or of 0."""
    from geotok.groups.so3 import random_rotation, so3_exp

    f64 = torch.float64
    if kind == "haar":
        R = random_rotation(shape, generator=gen, dtype=f64)
    else:
        axis = torch.randn(shape + (3,), generator=gen, dtype=f64)
        axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True).clamp_min(1e-12)
        u = torch.rand(shape, generator=gen, dtype=f64)
        delta = torch.exp(math.log(1e-9) + u * (math.log(1e-3) - math.log(1e-9)))  # log-uniform
        angle = math.pi - delta if kind == "near_pi" else delta
        R = so3_exp(axis * angle.unsqueeze(-1))
    t = torch.randn(shape + (3,), generator=gen, dtype=f64) * translation_scale
    return SE3.unchecked(R, t)


def _group_samples(
    g: Any, n_samples: int, seed: int, g_shape: Sequence[int], translation_scale: float
) -> list[Any]:
    if g is None:
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
            raise ValueError(f"n_samples: expected an int >= 1, got {n_samples!r}")
        gen = torch.Generator().manual_seed(int(seed))
        shape = tuple(int(s) for s in g_shape)
        kinds = DEFAULT_SAMPLE_KINDS
        return [_default_element(kinds[i % len(kinds)], shape, gen, translation_scale) for i in range(n_samples)]
    if isinstance(g, (SE3, Tensor)):
        return [g]
    if isinstance(g, (list, tuple)) and len(g) > 0 and all(isinstance(x, (SE3, Tensor)) for x in g):
        return list(g)
    raise TypeError(f"g: expected None, an SE3 (or angle tensor) or a list of them, got {type(g).__name__}")


#: the default of ``input_actions`` / ``output_actions``: inferred from the declared types of ``fn``
INFER: Any = "infer from fn.input_types / fn.output_types"


def check_equivariance(
    fn: Callable[..., Any],
    inputs: Any,
    input_actions: ActionSpec = INFER,
    output_actions: ActionSpec = INFER,
    g: Any = None,
    *,
    atol: float | None = None,
    rtol: float | None = None,
    n_samples: int = 3,
    seed: int = 0,
    g_shape: Sequence[int] = (),
    translation_scale: float = 1.0,
) -> EquivarianceReport:
    """Like :func:`assert_equivariant` but returns the report without raising."""
    args = inputs if isinstance(inputs, tuple) else (inputs,)
    if input_actions is INFER or output_actions is INFER:
        inferred_in, inferred_out = infer_actions(fn, len(args))
        input_actions = inferred_in if input_actions is INFER else input_actions
        output_actions = inferred_out if output_actions is INFER else output_actions
    if isinstance(input_actions, (tuple, list)):
        if len(input_actions) != len(args):
            raise ValueError(f"input_actions has {len(input_actions)} entries for {len(args)} input(s)")
        in_specs = list(input_actions)
    else:
        in_specs = [input_actions] * len(args)
    # resolve early so that a bad spec fails before fn runs
    for s in in_specs:
        if not isinstance(s, (tuple, list, Mapping)):
            as_action(s)
    samples = _group_samples(g, n_samples, seed, g_shape, translation_scale)
    device = _first_device(args)

    out = fn(*args)
    out64 = _to_dtype(out, torch.float64)
    report = EquivarianceReport(n_samples=len(samples))
    for s, gs in enumerate(samples):
        g64 = gs.to(dtype=torch.float64)
        if device is not None:
            g64 = g64.to(device=device)
        report.samples.append(_describe_g(g64))
        gx = tuple(_cast_like(_act(spec, g64, _to_dtype(x, torch.float64)), x) for spec, x in zip(in_specs, args))
        got = fn(*gx)
        want = _act(output_actions, g64, out64)
        got_leaves, want_leaves = _leaves(got, "out"), _leaves(want, "out")
        got_paths, want_paths = [p for p, _ in got_leaves], [p for p, _ in want_leaves]
        if got_paths != want_paths:
            raise AssertionError(
                f"the output structure changed under the group action: f(g.x) has leaves {got_paths}, "
                f"g.f(x) has {want_paths}"
            )
        for (path, a), (_, b) in zip(got_leaves, want_leaves):
            report.errors.append(_compare(path, a, b, s, atol, rtol))
    return report


def assert_equivariant(
    fn: Callable[..., Any],
    inputs: Any,
    input_actions: ActionSpec = INFER,
    output_actions: ActionSpec = INFER,
    g: Any = None,
    *,
    atol: float | None = None,
    rtol: float | None = None,
    n_samples: int = 3,
    seed: int = 0,
    g_shape: Sequence[int] = (),
    translation_scale: float = 1.0,
) -> EquivarianceReport:
    r"""Check :math:`f(g \cdot x) = g \cdot f(x)` and return the errors, or raise :class:`AssertionError`.

    For each group element ``g``: every input is cast to float64, transformed by its action,
    and cast back to its own dtype; ``fn`` runs on the transformed inputs (giving ``f(g.x)``) and
    on the original ones (giving ``f(x)``, whose action ``g.f(x)`` is computed in float64). Every
    tensor leaf of the outputs is compared (tensors; :class:`~geotok.groups.SE3` as rotation and
    translation; GeometricTokens as mask, then features and poses of the valid tokens; tuples,
    lists and dicts recursively) with ``max |f(g.x) - g.f(x)| <= atol + rtol * max |g.f(x)|``.

    ``fn`` must be deterministic: put modules in ``eval()`` mode (dropout) or fix the random
    state inside ``fn``, since ``f(x)`` and ``f(g.x)`` come from separate calls.

    Args:
        fn: the function or module under test; called as ``fn(*inputs)``.
        inputs: the positional arguments of ``fn`` as a tuple (any other object is one argument).
        input_actions: one action per input (a tuple/list), or one action for all inputs.
            See :func:`as_action` for what an action may be. Default: inferred from
            ``fn.input_types`` (a module that declares its types, :class:`DeclaresFeatureTypes`;
            see :func:`declared_action`), so ``assert_equivariant(layer, (tokens,))`` is enough.
        output_actions: the action on the output; a tuple/list/dict acts element-wise on a
            tuple/list/dict output. Default: inferred from ``fn.output_types``.
        g: the group element(s): an :class:`~geotok.groups.SE3` (its batch dims align with the
            leading dims of the inputs), a list of them, or ``None`` to draw ``n_samples``
            elements of batch shape ``g_shape`` from a generator seeded with ``seed``. The draws
            cycle through :data:`DEFAULT_SAMPLE_KINDS`: a Haar-random rotation, a rotation by an
            angle within ``1e-9 .. 1e-3`` of pi, one within ``1e-9 .. 1e-3`` of the identity
            (log-uniform, random axes), then again; translations are Gaussian with standard
            deviation ``translation_scale``. In property tests, prefer drawing ``g`` with
            :func:`geotok.testing.strategies.se3_elements`, which also covers exactly pi and
            translations up to ``1e3``.
        atol: absolute tolerance; default by the output leaf's dtype
            (:func:`~geotok.testing.tolerances.default_tolerance`).
        rtol: tolerance relative to the output leaf's scale ``max |g.f(x)|``; default by dtype.
        n_samples: how many elements to draw when ``g`` is ``None`` (default 3: one of each kind).
        seed: seed of the draws when ``g`` is ``None``.
        g_shape: batch shape of the drawn elements (default ``()``: one global transform).
        translation_scale: standard deviation of the drawn translations.

    Returns:
        The :class:`EquivarianceReport` (errors per leaf and element) when the check passes.

    Raises:
        AssertionError: with the worst errors (max abs error, relative error, which output leaf,
            which group element) when a leaf is beyond tolerance or the output structure changes.

    Example:
        >>> import torch
        >>> from geotok.testing import assert_equivariant, transform_points, invariant
        >>> centroid = lambda x: x.mean(dim=-2)
        >>> x = torch.randn(5, 3, dtype=torch.float64)
        >>> report = assert_equivariant(centroid, (x,), transform_points, transform_points)
        >>> report.passed
        True
    """
    report = check_equivariance(
        fn, inputs, input_actions, output_actions, g, atol=atol, rtol=rtol, n_samples=n_samples,
        seed=seed, g_shape=g_shape, translation_scale=translation_scale,
    )  # fmt: skip
    if not report.passed:
        raise AssertionError(f"{getattr(fn, '__name__', type(fn).__name__)} is not equivariant: {report}")
    return report


def assert_invariant(
    fn: Callable[..., Any],
    inputs: Any,
    input_actions: ActionSpec,
    g: Any = None,
    **kwargs: Any,
) -> EquivarianceReport:
    r"""Check :math:`f(g \cdot x) = f(x)`: :func:`assert_equivariant` with an invariant output.

    Keyword arguments are those of :func:`assert_equivariant`.
    """
    return assert_equivariant(fn, inputs, input_actions, invariant, g, **kwargs)
