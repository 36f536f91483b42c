"""Fisheye cameras: the Kannala-Brandt model (OpenCV's ``cv2.fisheye``) and the equidistant model.

A camera-frame point ``P = (X, Y, Z)`` at incidence ``theta = atan2(r, Z)``, ``r = |(X, Y)|``, maps to
the distorted angle

.. math::

   \\theta_d = \\theta \\,(1 + k_1 \\theta^2 + k_2 \\theta^4 + k_3 \\theta^6 + k_4 \\theta^8)

and to the normalized coordinates ``m = theta_d (X, Y) / r``, then to pixels through ``K``
(:mod:`geotok.cameras.base`). With ``k = 0`` this is the equidistant model ``theta_d = theta``.

**Unprojection** inverts the polynomial: ``theta_d = |m|`` is known, ``theta`` is found by a fixed
number of bisection steps on ``[0, max_incidence]`` (where the polynomial is increasing) followed
by a fixed number of Newton steps, both without autograd; one last Newton step is taken with
autograd enabled, so gradients are those of the implicit function ``theta(theta_d, k)``. The
direction is

.. math::

   d = (\\sin\\theta \\, m_x / \\theta_d,\\; \\sin\\theta \\, m_y / \\theta_d,\\; \\cos\\theta),

which is valid past 90 degrees (unlike OpenCV's output on the ``z = 1`` plane, ``tan theta``);
``sin theta / theta_d`` is evaluated with its Taylor expansion near the principal point, so
``d = (0, 0, 1)`` there without NaN values or NaN gradients.

**Valid domain.** The polynomial must be increasing, ``d theta_d / d theta > 0``, on the range in use,
or pixels have several rays. ``max_incidence`` bounds that range: points beyond it project with
``valid = False`` and pixels beyond ``theta_d(max_incidence)`` unproject with ``valid = False``.
By default ``max_incidence`` is the largest angle up to ``pi`` at which the polynomial is still
increasing, and construction fails if the image corners need a larger distorted angle; an explicit
``max_incidence`` fails construction if the polynomial is not increasing up to it.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from geotok.cameras.base import CameraModel, as_float_tensor
from geotok.cameras.pinhole import _intrinsics_from_args
from geotok.groups.validation import values_checked

__all__ = ["FisheyeCamera", "EquidistantCamera", "distorted_angle", "distorted_angle_derivative"]

_GRID = 4097  # monotonicity check on [0, pi]: spacing 7.7e-4 rad


def _poly(theta2: Tensor, k: Tensor) -> Tensor:
    k1, k2, k3, k4 = k.unbind(-1)
    return 1 + theta2 * (k1 + theta2 * (k2 + theta2 * (k3 + theta2 * k4)))


def distorted_angle(theta: Tensor, k: Tensor) -> Tensor:
    """``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``; ``k`` is ``(..., 4)``."""
    return theta * _poly(theta * theta, k)


def distorted_angle_derivative(theta: Tensor, k: Tensor) -> Tensor:
    """``d theta_d / d theta = 1 + 3 k1 theta^2 + 5 k2 theta^4 + 7 k3 theta^6 + 9 k4 theta^8``."""
    t2 = theta * theta
    k1, k2, k3, k4 = k.unbind(-1)
    return 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))


class FisheyeCamera(CameraModel):
    """Kannala-Brandt fisheye camera (the OpenCV fisheye model), see :mod:`geotok.cameras.fisheye`.

    Args:
        intrinsics: ``K``, shape ``(..., 3, 3)``; or give ``fx, fy, cx, cy`` (and ``skew``) instead.
            OpenCV's fisheye ``alpha`` corresponds to ``skew = alpha * fx``.
        distortion: ``(k1, k2, k3, k4)``, shape ``(..., 4)``, batch broadcastable with ``intrinsics``.
        width: image width in pixels.
        height: image height in pixels.
        max_incidence: the largest incidence angle (radians, ``(0, pi]``, a number or a tensor of the
            batch shape) of the valid domain; default: where the polynomial stops increasing, at most ``pi``.
        bisection_steps: bisection steps of the unprojection (bracket width ``max_incidence / 2**steps``).
        newton_steps: Newton steps of the unprojection after the bisection.
        validate: check the parameters: those of :class:`~geotok.cameras.base.CameraModel`, finite
            distortion, and a polynomial increasing over the range in use.
        allow_negative_focal: accept negative focal lengths (mirrored images).

    Raises:
        ValueError: bad shapes, non-finite values, singular ``K``, non-positive focal lengths, a
            principal point outside the image, or a non-monotonic distortion polynomial.
    """

    model = "fisheye"

    def __init__(
        self,
        intrinsics: Tensor | None = None,
        distortion: Any = None,
        *,
        width: int,
        height: int,
        fx: Any = None,
        fy: Any = None,
        cx: Any = None,
        cy: Any = None,
        skew: Any = None,
        max_incidence: Any = None,
        bisection_steps: int = 12,
        newton_steps: int = 4,
        validate: bool = True,
        allow_negative_focal: bool = False,
    ) -> None:
        K = _intrinsics_from_args(intrinsics, fx, fy, cx, cy, skew)
        super().__init__(K, width=width, height=height, validate=validate, allow_negative_focal=allow_negative_focal)
        if distortion is None:
            raise ValueError("distortion (k1, k2, k3, k4) is required; use EquidistantCamera for k = 0")
        k = as_float_tensor(distortion, "distortion", device=self._K.device)
        if k.ndim < 1 or k.shape[-1] != 4:
            raise ValueError(f"distortion must have shape (..., 4) = (k1, k2, k3, k4), got {tuple(k.shape)}")
        dtype = torch.promote_types(self._K.dtype, k.dtype)
        try:
            batch = torch.broadcast_shapes(self._K.shape[:-2], k.shape[:-1])
        except RuntimeError:
            raise ValueError(
                f"distortion batch shape {tuple(k.shape[:-1])} does not broadcast with the intrinsics batch shape "
                f"{tuple(self._K.shape[:-2])}"
            ) from None
        self._K = self._K.to(dtype).expand(batch + (3, 3))
        self._k = k.to(dtype).expand(batch + (4,))
        for name, value in (("bisection_steps", bisection_steps), ("newton_steps", newton_steps)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name}: expected a non-negative int, got {value!r}")
        self.bisection_steps = bisection_steps
        self.newton_steps = newton_steps
        validate = validate and values_checked()  # value checks are skipped while torch.compile traces
        if validate and not bool(torch.isfinite(self._k.detach()).all()):
            raise ValueError("distortion: expected finite values, got NaN or infinite values")
        self._max_incidence = self._init_max_incidence(max_incidence, validate)

    # ------------------------------------------------------------------ domain
    def _init_max_incidence(self, max_incidence: Any, validate: bool) -> Tensor:
        k = self._k.detach().to(torch.float64)
        grid = torch.linspace(0.0, math.pi, _GRID, dtype=torch.float64, device=k.device)
        slope = distorted_angle_derivative(grid, k.unsqueeze(-2))  # (*batch, G)
        if max_incidence is None:
            bad = slope <= 0
            first_bad = torch.where(bad.any(-1), bad.to(torch.int64).argmax(-1), torch.full_like(bad[..., 0], _GRID, dtype=torch.int64))
            idx = (first_bad - 1).clamp(min=0)
            theta_max = torch.where(first_bad >= _GRID, torch.full_like(grid[0], math.pi), grid[idx.clamp(max=_GRID - 1)])
            if validate:
                if bool((theta_max <= 0).any()):
                    raise ValueError("distortion is not monotonic at all: d theta_d / d theta <= 0 near theta = 0")
                self._check_image_covered(theta_max, k, first_bad < _GRID)
            return theta_max.to(self.dtype)
        mi = as_float_tensor(max_incidence, "max_incidence", dtype=torch.float64, device=k.device)
        try:
            mi = mi.expand(self.batch_shape)
        except RuntimeError:
            raise ValueError(
                f"max_incidence of shape {tuple(mi.shape)} does not broadcast to batch_shape {tuple(self.batch_shape)}"
            ) from None
        if validate:
            if not bool(torch.isfinite(mi).all()) or bool((mi <= 0).any()) or bool((mi > math.pi + 1e-12).any()):
                raise ValueError(f"max_incidence must lie in (0, pi] radians, got {mi.tolist()}")
            inside = grid <= mi.unsqueeze(-1)
            ok = ((slope > 0) | ~inside).all(-1) & (distorted_angle_derivative(mi, k) > 0)
            if not bool(ok.all()):
                worst = torch.where(inside, slope, torch.full_like(slope, math.inf)).amin(-1)
                raise ValueError(
                    "distortion polynomial is not monotonic on [0, max_incidence]: d theta_d / d theta reaches "
                    f"{float(worst.min()):.4g} <= 0; pass a smaller max_incidence or check the coefficients"
                )
        return mi.clamp(max=math.pi).to(self.dtype)

    def _check_image_covered(self, theta_max: Tensor, k: Tensor, folded: Tensor) -> None:
        """Reject polynomials that stop increasing before the image corners (pixels with several rays).

        Corners beyond ``theta_d(pi)`` of a polynomial increasing up to ``pi`` (a circular fisheye on a
        larger sensor) have no ray at all: they are masked, not rejected.
        """
        K = self._K.detach().to(torch.float64)
        w, h = self.width, self.height
        corners = torch.tensor([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]],
                               dtype=torch.float64, device=K.device)
        m = self._pixels_to_normalized(corners, K.unsqueeze(-3))  # (*batch, 4, 2)
        rho = torch.linalg.vector_norm(m, dim=-1).amax(-1)
        rho_max = distorted_angle(theta_max, k)
        bad = (rho > rho_max * (1 + 1e-9)) & folded
        if bool(bad.any()):
            i = int(torch.argmax(torch.where(bad, rho - rho_max, torch.full_like(rho, -math.inf)).reshape(-1)))
            raise ValueError(
                "distortion polynomial is not monotonic over the image: theta_d stops increasing at theta = "
                f"{math.degrees(float(theta_max.reshape(-1)[i])):.2f} deg (theta_d = {float(rho_max.reshape(-1)[i]):.4f}) "
                f"but the image corners need theta_d = {float(rho.reshape(-1)[i]):.4f}; pixels there would have no "
                "unique ray (check distortion and intrinsics, or pass max_incidence to mask them)"
            )

    @property
    def distortion(self) -> Tensor:
        """``(k1, k2, k3, k4)``, shape ``(*batch_shape, 4)``."""
        return self._k

    @property
    def max_incidence(self) -> Tensor:
        """Largest incidence angle of the valid domain in radians, shape ``batch_shape``."""
        return self._max_incidence

    @property
    def max_distorted_angle(self) -> Tensor:
        """``theta_d(max_incidence)``: the largest ``|m|`` that unprojects, shape ``batch_shape``."""
        return distorted_angle(self._max_incidence, self._k)

    def _lens_parameters(self) -> dict[str, Tensor]:
        return {"k": self._k, "max_incidence": self._max_incidence}

    def _tensors(self) -> dict[str, tuple[Tensor, int]]:
        return {"_K": (self._K, 2), "_k": (self._k, 1), "_max_incidence": (self._max_incidence, 0)}

    # ------------------------------------------------------------------ lens
    def _direction_to_normalized(self, points: Tensor, params: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        k, theta_max = params["k"], params["max_incidence"]
        x, y, z = points.unbind(-1)
        r2 = x * x + y * y
        degenerate = r2 <= 0
        r = torch.sqrt(torch.where(degenerate, torch.ones_like(r2), r2))
        r = torch.where(degenerate, torch.zeros_like(r), r)
        origin_or_back = degenerate & (z <= 0)
        z_s = torch.where(origin_or_back, torch.ones_like(z), z)
        theta = torch.atan2(r, z_s)
        valid = (theta <= theta_max) & ~origin_or_back
        theta_c = torch.minimum(theta, theta_max)
        poly = _poly(theta_c * theta_c, k)
        # ratio = theta_d / r = poly * theta / r; near the axis theta / r = atan(q) / (q z) with q = r / z
        near = (z_s > 0) & (r < 1e-4 * z_s)
        q = torch.where(near, r / z_s, torch.zeros_like(r))
        r_s = torch.where(near, torch.ones_like(r), r)
        ratio = torch.where(near, poly * (1 - q * q / 3) / z_s, poly * theta_c / r_s)
        return torch.stack([x * ratio, y * ratio], dim=-1), valid

    def _solve_theta(self, rho: Tensor, k: Tensor, theta_max: Tensor) -> Tensor:
        """theta with theta_d(theta) = rho on [0, theta_max] (rho already clamped), differentiable."""
        with torch.no_grad():
            shape = torch.broadcast_shapes(rho.shape, theta_max.shape, k.shape[:-1])
            rho_d, k_d = rho.detach().expand(shape), k.detach()
            lo = torch.zeros_like(rho_d)
            hi = theta_max.detach().expand(shape).clone()
            for _ in range(self.bisection_steps):
                mid = 0.5 * (lo + hi)
                above = distorted_angle(mid, k_d) > rho_d
                hi = torch.where(above, mid, hi)
                lo = torch.where(above, lo, mid)
            f_lo = distorted_angle(lo, k_d) - rho_d
            f_hi = distorted_angle(hi, k_d) - rho_d
            span = f_hi - f_lo
            frac = torch.where(span > 0, -f_lo / torch.where(span > 0, span, torch.ones_like(span)), torch.zeros_like(span))
            theta = lo + frac.clamp(0, 1) * (hi - lo)
            for _ in range(self.newton_steps):
                slope = distorted_angle_derivative(theta, k_d)
                theta = (theta - (distorted_angle(theta, k_d) - rho_d) / slope).clamp(min=lo, max=hi)
        # one differentiable Newton step: its gradient is the implicit-function gradient
        return theta - (distorted_angle(theta, k) - rho) / distorted_angle_derivative(theta, k)

    def _normalized_to_direction(
        self, m: Tensor, params: dict[str, Tensor], *, jacobian: bool
    ) -> tuple[Tensor, Tensor | None, Tensor]:
        k, theta_max = params["k"], params["max_incidence"]
        mx, my = m.unbind(-1)
        rho2 = mx * mx + my * my
        zero = rho2 <= 0
        rho = torch.sqrt(torch.where(zero, torch.ones_like(rho2), rho2))
        rho = torch.where(zero, torch.zeros_like(rho), rho)
        rho_max = distorted_angle(theta_max, k)
        valid = (rho <= rho_max * (1 + 1e-12)) & torch.isfinite(rho)
        rho_c = torch.minimum(rho, rho_max)
        theta = self._solve_theta(rho_c, k, theta_max)
        k1 = k[..., 0]
        small = rho_c < 1e-4
        rho_s = torch.where(small, torch.ones_like(rho_c), rho_c)
        sin_t, cos_t = torch.sin(theta), torch.cos(theta)
        # a = sin(theta) / rho -> 1 - (k1 + 1/6) rho^2 near the principal point
        a = torch.where(small, 1 - (k1 + 1.0 / 6.0) * rho_c * rho_c, sin_t / rho_s)
        # for pixels clamped to the border, scale m onto the border so the direction stays a unit vector
        scale = torch.where(valid | zero, torch.ones_like(rho), rho_c / torch.where(zero, torch.ones_like(rho), rho))
        mx_c, my_c = mx * scale, my * scale
        d = torch.stack([a * mx_c, a * my_c, cos_t], dim=-1)
        jac = None
        if jacobian:
            dtheta = 1.0 / distorted_angle_derivative(theta, k)  # d theta / d rho
            # c = a'(rho) / rho = (cos(theta) theta' rho - sin(theta)) / rho^3 -> -2 (k1 + 1/6)
            c = torch.where(small, -2.0 * (k1 + 1.0 / 6.0), (cos_t * dtheta * rho_s - sin_t) / rho_s**3)
            col_x = torch.stack([a + c * mx_c * mx_c, c * mx_c * my_c, -a * dtheta * mx_c], dim=-1)
            col_y = torch.stack([c * mx_c * my_c, a + c * my_c * my_c, -a * dtheta * my_c], dim=-1)
            jac = torch.stack([col_x, col_y], dim=-1)
        return d, jac, valid

    def __repr__(self) -> str:
        return super().__repr__()[:-1] + f", max_incidence_deg<={math.degrees(float(self._max_incidence.max())):.1f})"


class EquidistantCamera(FisheyeCamera):
    """Equidistant fisheye camera, ``theta_d = theta``: a :class:`FisheyeCamera` with ``k = 0``.

    Takes the arguments of :class:`FisheyeCamera` except ``distortion``; the valid domain extends to
    ``pi`` by default.
    """

    model = "equidistant"

    def __init__(self, intrinsics: Tensor | None = None, *, width: int, height: int, **kwargs: Any) -> None:
        if "distortion" in kwargs:
            raise TypeError("EquidistantCamera has no distortion argument (k = 0); use FisheyeCamera")
        K = _intrinsics_from_args(
            intrinsics, kwargs.pop("fx", None), kwargs.pop("fy", None), kwargs.pop("cx", None), kwargs.pop("cy", None),
            kwargs.pop("skew", None),
        )
        K = as_float_tensor(K, "intrinsics")
        if K.ndim < 2 or K.shape[-2:] != (3, 3):
            raise ValueError(f"intrinsics must have shape (..., 3, 3), got {tuple(K.shape)}")
        zeros = torch.zeros(K.shape[:-2] + (4,), dtype=K.dtype, device=K.device)
        super().__init__(K, zeros, width=width, height=height, **kwargs)
