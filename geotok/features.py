r"""Feature types: how the group acts on a token's feature vector.

A :class:`FeatureType` lists multiplicities of scalars, vectors, points and (optionally) higher-degree
SO(3) irreps. It fixes the layout of the last dimension of a feature tensor::

    [ scalars (s) | vectors (v*3) | points (p*3) | irreps ... ]

Each vector and point is a contiguous ``(x, y, z)`` triple. Irreps follow in the order of the
``irreps`` tuple; an irrep of degree ``l`` and multiplicity ``m`` takes ``m`` contiguous blocks of
``2l+1`` channels in e3nn's real basis (for ``l = 1`` that basis is ``(x, y, z)``; see
:mod:`geotok.groups.reps`). The group acts by

* scalars: trivially,
* vectors: ``v -> R v``,
* points: ``p -> R p + t``,
* irreps of degree ``l``: ``z -> D^l(R) z``.

Feature types are immutable values written in a compact string form (e3nn-like)::

    FeatureType.parse("64s+64v+64p+8x2e") == FeatureType(64, 64, 64, ((2, 8),))

with ``s``/``v``/``p`` for scalars/vectors/points and ``mxl<p>`` for ``m`` copies of the degree-``l``
irrep, ``<p>`` its parity letter (``e`` for even ``l``, ``o`` for odd ``l``; optional when parsing).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple

import torch
from torch import Tensor

from geotok.groups.validation import check_features, check_int
from geotok.groups.reps import DirectSumRep, PointRep, Representation, ScalarRep, VectorRep, WignerDRep, prepare_wigner

__all__ = ["FeatureType", "FeatureParts", "FeatureBlock", "as_feature_type"]


class FeatureBlock(NamedTuple):
    """One block of a feature layout: ``multiplicity`` contiguous channels of one kind.

    Yielded by :meth:`FeatureType.blocks`, in layout order. The block takes the channels
    ``slice`` of the last dimension, laid out as ``multiplicity`` contiguous groups of
    :attr:`channel_dim` components (``x[..., block.slice].reshape(..., multiplicity, channel_dim)``).

    The fields:

    * ``kind``: ``"scalars"``, ``"vectors"``, ``"points"`` or ``"irreps"`` (the kinds of
      :mod:`geotok.groups.block_actions`);
    * ``slice``: the block's channels in the last dimension;
    * ``multiplicity``: the number of channels;
    * ``l``: the degree of the rotation's action on one channel: 0 for scalars, 1 for vectors and
      points, the irrep degree for irreps.
    """

    kind: str
    slice: slice
    multiplicity: int
    l: int

    @property
    def channel_dim(self) -> int:
        """Components per channel, ``2 l + 1`` (1, 3, 3 or ``2l+1``)."""
        return 2 * self.l + 1

    @property
    def width(self) -> int:
        """Channels the block takes in the last dimension, ``multiplicity * channel_dim``."""
        return self.multiplicity * self.channel_dim


def _check_count(value: Any, name: str) -> int:
    return check_int(value, name)


def _normalize_irreps(irreps: Any) -> tuple[tuple[int, int], ...]:
    if isinstance(irreps, Mapping):
        items = list(irreps.items())
    else:
        try:
            items = list(irreps)
        except TypeError:
            raise TypeError(
                f"irreps: expected a sequence of (l, multiplicity) pairs, got {type(irreps).__name__}"
            ) from None
    out: list[tuple[int, int]] = []
    seen: set[int] = set()
    for i, item in enumerate(items):
        try:
            l, m = item
        except (TypeError, ValueError):
            raise ValueError(f"irreps[{i}]: expected an (l, multiplicity) pair, got {item!r}") from None
        l = _check_count(l, f"irreps[{i}] degree l")
        m = _check_count(m, f"irreps[{i}] multiplicity")
        if l < 1:
            raise ValueError(f"irreps[{i}]: expected a degree l >= 1 (use scalars for l = 0), got l = {l}")
        if l in seen:
            raise ValueError(f"irreps: expected each degree once, got degree l = {l} twice")
        seen.add(l)
        if m > 0:
            out.append((l, m))
    return tuple(out)


def _parity_letter(l: int) -> str:
    return "e" if l % 2 == 0 else "o"


_TERM = re.compile(r"^(\d+)([svp])$|^(\d+)x(\d+)([eo]?)$")


@dataclass(frozen=True)
class FeatureType:
    """Multiplicities of the parts of a feature vector (see the module notes for the layout).

    Args:
        scalars: number of invariant scalars ``s``.
        vectors: number of 3D vectors ``v`` (rotate).
        points: number of 3D points ``p`` (rotate and translate).
        irreps: ``((l, multiplicity), ...)`` with ``l >= 1``, each degree at most once; entries of
            multiplicity 0 are dropped. A mapping ``{l: multiplicity}`` is accepted too.

    Raises:
        TypeError: a count is not an int.
        ValueError: a count is negative, ``l < 1``, or a degree repeats.
    """

    scalars: int = 0
    vectors: int = 0
    points: int = 0
    irreps: tuple[tuple[int, int], ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "scalars", _check_count(self.scalars, "scalars"))
        object.__setattr__(self, "vectors", _check_count(self.vectors, "vectors"))
        object.__setattr__(self, "points", _check_count(self.points, "points"))
        object.__setattr__(self, "irreps", _normalize_irreps(self.irreps))
        # built now rather than on first use inside a torch.compile trace (a graph break there):
        # the representation and, for irreps, the Wigner-D constants
        if self.irreps:
            prepare_wigner(max(l for l, _ in self.irreps))
        self.representation  # noqa: B018 (fills the cached property)

    # -- string form ---------------------------------------------------------------------------

    @classmethod
    def parse(cls, spec: str) -> "FeatureType":
        """Parse the string form, e.g. ``"64s+64v+64p+8x2e"``.

        Terms are joined by ``+`` (whitespace ignored) and must follow the layout order: scalars,
        vectors, points, then irreps; each kind appears at most once. ``""`` is the empty type.

        Raises:
            TypeError: ``spec`` is not a string.
            ValueError: malformed term, wrong order, repeated kind, or a parity letter that does not
                match ``(-1)**l``.
        """
        if not isinstance(spec, str):
            raise TypeError(f"spec: expected a str, got {type(spec).__name__}")
        text = "".join(spec.split())
        if text == "":
            return cls()
        counts = {"s": 0, "v": 0, "p": 0}
        irreps: list[tuple[int, int]] = []
        order = {"s": 0, "v": 1, "p": 2}
        last = -1
        seen_l: set[int] = set()
        for term in text.split("+"):
            match = _TERM.match(term)
            if match is None:
                raise ValueError(
                    f"spec {spec!r}: cannot parse term {term!r}; expected '<n>s', '<n>v', '<n>p' or "
                    "'<m>x<l>e'/'<m>x<l>o' (e.g. '64s+64v+64p+8x2e')"
                )
            if match.group(2) is not None:
                kind = match.group(2)
                if order[kind] <= last:
                    raise ValueError(
                        f"spec {spec!r}: term {term!r} out of order or repeated; terms follow the layout "
                        "order scalars (s), vectors (v), points (p), then irreps"
                    )
                last = order[kind]
                counts[kind] = int(match.group(1))
            else:
                m, l, parity = int(match.group(3)), int(match.group(4)), match.group(5)
                if l < 1:
                    raise ValueError(f"spec {spec!r}: term {term!r} has l = 0; write scalars as '<n>s'")
                if parity and parity != _parity_letter(l):
                    raise ValueError(
                        f"spec {spec!r}: term {term!r} has parity {parity!r} but degree {l} has parity "
                        f"{_parity_letter(l)!r}; geotok's irreps are SO(3) irreps with parity (-1)**l"
                    )
                if l in seen_l:
                    raise ValueError(f"spec {spec!r}: degree l = {l} appears twice")
                seen_l.add(l)
                last = 3
                irreps.append((l, m))
        return cls(counts["s"], counts["v"], counts["p"], tuple(irreps))

    def __str__(self) -> str:
        terms = [f"{n}{k}" for n, k in ((self.scalars, "s"), (self.vectors, "v"), (self.points, "p")) if n]
        terms += [f"{m}x{l}{_parity_letter(l)}" for l, m in self.irreps]
        return "+".join(terms)

    def __repr__(self) -> str:
        return f"FeatureType({str(self)!r})"

    # -- sizes and slices ----------------------------------------------------------------------

    @property
    def scalar_dim(self) -> int:
        """Channels taken by scalars (``s``)."""
        return self.scalars

    @property
    def vector_dim(self) -> int:
        """Channels taken by vectors (``3 v``)."""
        return 3 * self.vectors

    @property
    def point_dim(self) -> int:
        """Channels taken by points (``3 p``)."""
        return 3 * self.points

    @property
    def irreps_dim(self) -> int:
        """Channels taken by all irreps (``sum m (2l+1)``)."""
        return sum(m * (2 * l + 1) for l, m in self.irreps)

    @property
    def dim(self) -> int:
        """Total width ``C`` of a feature vector of this type."""
        return self.scalar_dim + self.vector_dim + self.point_dim + self.irreps_dim

    @property
    def is_empty(self) -> bool:
        """``True`` when the type has no channels (``dim == 0``)."""
        return self.dim == 0

    @property
    def scalar_slice(self) -> slice:
        """Slice of the scalars in the last dimension."""
        return slice(0, self.scalar_dim)

    @property
    def vector_slice(self) -> slice:
        """Slice of the vectors (``3 v`` channels, ``(x, y, z)`` triples)."""
        start = self.scalar_dim
        return slice(start, start + self.vector_dim)

    @property
    def point_slice(self) -> slice:
        """Slice of the points (``3 p`` channels, ``(x, y, z)`` triples)."""
        start = self.scalar_dim + self.vector_dim
        return slice(start, start + self.point_dim)

    @property
    def irreps_slice(self) -> slice:
        """Slice of all irreps together."""
        start = self.scalar_dim + self.vector_dim + self.point_dim
        return slice(start, start + self.irreps_dim)

    def blocks(self) -> tuple[FeatureBlock, ...]:
        """The non-empty blocks of the layout, in order: scalars, vectors, points, then each irrep degree.

        Code that walks the layout (the representation, :meth:`split_heads`, the layer norm, the
        fused attention) walks these.

        Example::

            >>> [(b.kind, b.slice, b.multiplicity) for b in FeatureType.parse("2s+1p+1x2e").blocks()]
            [('scalars', slice(0, 2, None), 2), ('points', slice(2, 5, None), 1), ('irreps', slice(5, 10, None), 1)]
        """
        return self._blocks

    @functools.cached_property
    def _blocks(self) -> tuple[FeatureBlock, ...]:
        kinds = [("scalars", self.scalars, 0), ("vectors", self.vectors, 1), ("points", self.points, 1)]
        kinds += [("irreps", m, l) for l, m in self.irreps]
        out, start = [], 0
        for kind, m, l in kinds:
            width = m * (2 * l + 1)
            if width:
                out.append(FeatureBlock(kind, slice(start, start + width), m, l))
            start += width
        return tuple(out)

    @property
    def irrep_slices(self) -> dict[int, slice]:
        """``{l: slice}`` of each irrep degree, in layout order."""
        return {b.l: b.slice for b in self.blocks() if b.kind == "irreps"}

    def irrep_slice(self, l: int) -> slice:
        """Slice of the degree-``l`` irreps. Raises ``KeyError`` if the type has none of degree ``l``."""
        slices = self.irrep_slices
        if l not in slices:
            raise KeyError(f"feature type {str(self)!r} has no irreps of degree l = {l}")
        return slices[l]

    def irrep_multiplicity(self, l: int) -> int:
        """Multiplicity of the degree-``l`` irrep (0 when absent)."""
        return dict(self.irreps).get(l, 0)

    # -- representation and action -------------------------------------------------------------

    @functools.cached_property
    def representation(self) -> DirectSumRep:
        """The group representation on features of this type (built once per type)."""
        kinds = {"scalars": ScalarRep, "vectors": VectorRep, "points": PointRep}
        reps: list[Representation] = [
            WignerDRep(b.l, b.multiplicity) if b.kind == "irreps" else kinds[b.kind](b.multiplicity)
            for b in self.blocks()
        ]
        return DirectSumRep(reps)

    def check_features(self, x: Any, name: str = "features") -> Tensor:
        """Validate a feature tensor of this type and return it.

        Args:
            x: candidate tensor, expected shape ``(..., dim)``, floating point.
            name: argument name used in error messages.

        Raises:
            TypeError: ``x`` is not a floating-point tensor.
            ValueError: its last dimension is not :attr:`dim`.
        """
        check_features(x, name, self.dim, what=f"for feature type {str(self)!r}")
        return x

    def apply(self, g: Any, x: Tensor) -> Tensor:
        r"""Global action :math:`\rho(g)\,x` on features ``x (..., dim)``.

        ``g`` is an :class:`~geotok.groups.se3.SE3` whose batch shape broadcasts with
        ``x.shape[:-1]``. Returns a tensor of the broadcast batch shape ``+ (dim,)``.
        """
        self.check_features(x, "x")
        return self.representation.apply(g, x)

    def apply_inverse(self, g: Any, x: Tensor) -> Tensor:
        r""":math:`\rho(g)^{-1}\,x`; shapes as in :meth:`apply`."""
        self.check_features(x, "x")
        return self.representation.apply_inverse(g, x)

    # -- split / join ----------------------------------------------------------------------------

    def split(self, x: Tensor) -> "FeatureParts":
        """Split ``x (..., dim)`` into its parts (views of ``x`` where possible).

        Returns:
            :class:`FeatureParts` with scalars ``(..., s)``, vectors ``(..., v, 3)``, points
            ``(..., p, 3)`` and irreps ``{l: (..., m, 2l+1)}``.
        """
        self.check_features(x, "x")
        batch = tuple(x.shape[:-1])
        irreps = {
            b.l: x[..., b.slice].reshape(*batch, b.multiplicity, b.channel_dim)
            for b in self.blocks()
            if b.kind == "irreps"
        }
        return FeatureParts(
            scalars=x[..., self.scalar_slice],
            vectors=x[..., self.vector_slice].reshape(*batch, self.vectors, 3),
            points=x[..., self.point_slice].reshape(*batch, self.points, 3),
            irreps=irreps,
        )

    def join(self, parts: "FeatureParts") -> Tensor:
        """Inverse of :meth:`split`: concatenate the parts into ``(..., dim)``.

        All parts must share one batch shape. A part of width 0 may be ``None``.

        Raises:
            TypeError: ``parts`` is not a :class:`FeatureParts`.
            ValueError: a part has the wrong shape, or the batch shapes or dtypes differ.
        """
        if not isinstance(parts, FeatureParts):
            raise TypeError(f"parts: expected a FeatureParts, got {type(parts).__name__}")
        expected: list[tuple[str, Tensor | None, tuple[int, ...]]] = [
            ("parts.scalars", parts.scalars, (self.scalars,)),
            ("parts.vectors", parts.vectors, (self.vectors, 3)),
            ("parts.points", parts.points, (self.points, 3)),
        ]
        extra = set(parts.irreps) - {l for l, _ in self.irreps}
        if any(parts.irreps[l] is not None and parts.irreps[l].numel() > 0 for l in extra):
            raise ValueError(
                f"parts.irreps: expected the degrees of feature type {str(self)!r}, got extra degrees {sorted(extra)}"
            )
        for l, m in self.irreps:
            expected.append((f"parts.irreps[{l}]", parts.irreps.get(l), (m, 2 * l + 1)))
        batch: tuple[int, ...] | None = None
        ref: Tensor | None = None
        for name, t, tail in expected:
            if t is None:
                continue
            if not isinstance(t, Tensor):
                raise TypeError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
            if t.ndim < len(tail) or tuple(t.shape[t.ndim - len(tail):]) != tail:
                raise ValueError(f"{name}: expected shape (..., {', '.join(map(str, tail))}), got {tuple(t.shape)}")
            b = tuple(t.shape[: t.ndim - len(tail)])
            if batch is None:
                batch, ref = b, t
            elif b != batch:
                raise ValueError(f"{name}: expected the batch shape {batch} of the earlier parts, got {b}")
            elif t.dtype != ref.dtype or t.device != ref.device:  # type: ignore[union-attr]
                raise ValueError(
                    f"{name}: expected the dtype/device {ref.dtype}/{ref.device} of the earlier parts, "  # type: ignore[union-attr]
                    f"got {t.dtype}/{t.device}"
                )
        if ref is None or batch is None:
            raise ValueError("parts: expected at least one tensor (to infer the batch shape), got none")
        pieces = []
        for name, t, tail in expected:
            width = 1
            for d in tail:
                width *= d
            if t is None:
                if width:
                    raise ValueError(f"{name}: expected {width} channels for feature type {str(self)!r}, got None")
                continue
            pieces.append(t.reshape(*batch, width))
        if not pieces:
            return ref.new_zeros(*batch, 0)
        return pieces[0] if len(pieces) == 1 else torch.cat(pieces, dim=-1)

    # -- arithmetic on types ---------------------------------------------------------------------

    def per_head(self, num_heads: int) -> "FeatureType":
        """The type of one head's slice: every multiplicity divided by ``num_heads``.

        A per-head tensor is laid out ``(..., num_heads, per_head(num_heads).dim)``, each head's slice
        by this type (the convention of :class:`geotok.nn.GTAttention`, whose learned projections
        produce that layout directly). A tensor laid out by ``self`` is *not* per-head after a plain
        ``reshape(..., num_heads, -1)``: use :meth:`split_heads` / :meth:`merge_heads`.

        Raises:
            ValueError: ``num_heads`` is not a positive int, or a multiplicity is not divisible by it
                (the message names the field).
        """
        check_int(num_heads, "num_heads", minimum=1)
        fields = [("scalars", self.scalars), ("vectors", self.vectors), ("points", self.points)]
        fields += [(f"irreps degree l={l} multiplicity", m) for l, m in self.irreps]
        for name, value in fields:
            if value % num_heads:
                raise ValueError(
                    f"num_heads: expected a divisor of every multiplicity of feature type {str(self)!r}, got "
                    f"{num_heads} ({name} = {value} is not divisible by num_heads = {num_heads})"
                )
        return FeatureType(
            self.scalars // num_heads,
            self.vectors // num_heads,
            self.points // num_heads,
            tuple((l, m // num_heads) for l, m in self.irreps),
        )

    def split_heads(self, x: Tensor, num_heads: int) -> Tensor:
        """Rearrange ``x (..., dim)`` into per-head features ``(..., num_heads, dim // num_heads)``.

        Head ``k`` takes the ``k``-th contiguous chunk of every part (scalars, vectors, points, each
        irrep degree), so each head's slice is laid out by :meth:`per_head` and
        ``per_head(h).apply(g.unsqueeze(-1), split_heads(x, h)) == split_heads(apply(g, x), h)``.
        (A plain ``x.reshape(..., h, -1)`` would mix the parts.) Inverse: :meth:`merge_heads`.

        Raises:
            ValueError: a multiplicity is not divisible by ``num_heads`` (see :meth:`per_head`), or
                ``x`` does not have ``dim`` channels.
        """
        head = self.per_head(num_heads)
        self.check_features(x, "x")
        batch = tuple(x.shape[:-1])
        pieces = [x[..., b.slice].reshape(*batch, num_heads, b.width // num_heads) for b in self.blocks()]
        if not pieces:
            return x.reshape(*batch, num_heads, 0)
        out = pieces[0] if len(pieces) == 1 else torch.cat(pieces, dim=-1)
        assert out.shape[-1] == head.dim
        return out

    def merge_heads(self, x: Tensor) -> Tensor:
        """Inverse of :meth:`split_heads`: ``(..., num_heads, dim // num_heads)`` -> ``(..., dim)``.

        Raises:
            ValueError: ``x`` is not ``(..., h, per_head(h).dim)`` for its ``h = x.shape[-2]``.
        """
        if not isinstance(x, Tensor) or x.ndim < 2:
            shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
            raise ValueError(f"x: expected shape (..., num_heads, head_dim), got {shape}")
        num_heads = x.shape[-2]
        head = self.per_head(num_heads)
        head.check_features(x, "x")
        batch = tuple(x.shape[:-2])
        pieces = [x[..., b.slice].reshape(*batch, num_heads * b.width) for b in head.blocks()]
        if not pieces:
            return x.reshape(*batch, 0)
        return pieces[0] if len(pieces) == 1 else torch.cat(pieces, dim=-1)

    def scaled(self, k: int) -> "FeatureType":
        """Every multiplicity multiplied by ``k >= 0`` (e.g. ``head_type.scaled(num_heads)``)."""
        check_int(k, "k")
        return FeatureType(
            self.scalars * k, self.vectors * k, self.points * k, tuple((l, m * k) for l, m in self.irreps)
        )

    def __add__(self, other: "FeatureType") -> "FeatureType":
        """Sum of multiplicities (irreps merged by degree, in order of first appearance).

        Note that this is the type of the *merged* layout, not of ``torch.cat([x, y], -1)``.
        """
        if not isinstance(other, FeatureType):
            return NotImplemented
        irreps = dict(self.irreps)
        for l, m in other.irreps:
            irreps[l] = irreps.get(l, 0) + m
        return FeatureType(
            self.scalars + other.scalars,
            self.vectors + other.vectors,
            self.points + other.points,
            tuple(irreps.items()),
        )


def as_feature_type(value: "FeatureType | str", name: str) -> FeatureType:
    """A :class:`FeatureType` from a type or its string form (:meth:`FeatureType.parse`).

    Args:
        value: a :class:`FeatureType` or a string such as ``"8s+4v+4p"``.
        name: the argument name used in the error message.

    Raises:
        TypeError: ``value`` is neither (the message names ``name``).
    """
    if isinstance(value, str):
        return FeatureType.parse(value)
    if not isinstance(value, FeatureType):
        raise TypeError(f"{name}: expected a FeatureType or its string form, got {type(value).__name__}")
    return value


@dataclass
class FeatureParts:
    """The parts of a feature tensor, as returned by :meth:`FeatureType.split`.

    Attributes:
        scalars: ``(..., s)``.
        vectors: ``(..., v, 3)``.
        points: ``(..., p, 3)``.
        irreps: ``{l: (..., m, 2l+1)}``, one entry per irrep degree of the type.
    """

    scalars: Tensor
    vectors: Tensor
    points: Tensor
    irreps: dict[int, Tensor] = field(default_factory=dict)

    def map(self, fn: Any) -> "FeatureParts":
        """Apply ``fn`` to every tensor (e.g. ``parts.map(lambda t: t.detach())``)."""
        return FeatureParts(
            fn(self.scalars), fn(self.vectors), fn(self.points), {l: fn(t) for l, t in self.irreps.items()}
        )
