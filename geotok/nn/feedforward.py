"""Token-wise feed-forward network on canonical features."""

from __future__ import annotations

from typing import Callable

from torch import Tensor, nn

from geotok.features import FeatureType, as_feature_type
from geotok.groups.validation import check_int, check_probability
from geotok.nn.declared import DeclaredTypes
from geotok.tokens import GeometricTokens, check_tokens

__all__ = ["GeometricFeedForward", "make_activation"]

_ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "gelu": nn.GELU,
    "relu": nn.ReLU,
    "silu": nn.SiLU,
    "mish": nn.Mish,
}


def make_activation(name: str) -> nn.Module:
    """An activation module by name (``"gelu"``, ``"relu"``, ``"silu"``, ``"mish"``)."""
    if name not in _ACTIVATIONS:
        raise ValueError(f"activation: expected one of {sorted(_ACTIVATIONS)}, got {name!r}")
    return _ACTIVATIONS[name]()


class GeometricFeedForward(DeclaredTypes, nn.Module):
    """Two-layer MLP applied to every token's canonical features; poses and mask are unchanged.

    The features are expressed in each token's own frame and are invariant under the global
    action, so any function of them, this MLP included, keeps the tokens equivariant (RAVEN
    section 4.1).

    Args:
        feature_type: type of the input features.
        hidden_dim: width of the hidden layer (default ``4 * feature_type.dim``).
        output_type: type of the output features (default ``feature_type``).
        activation: ``"gelu"`` (default), ``"relu"``, ``"silu"`` or ``"mish"``.
        dropout: dropout after the activation (training only).
        bias: biases in the linear layers.

    Shapes:
        Accepts :class:`~geotok.tokens.GeometricTokens` (features ``(..., N, C_in)``) and returns
        tokens with features ``(..., N, C_out)``; a plain tensor ``(..., C_in)`` gives ``(..., C_out)``.
    """

    input_type_attributes = ("feature_type",)
    output_type_attribute = "output_type"

    def __init__(
        self,
        feature_type: FeatureType | str,
        hidden_dim: int | None = None,
        *,
        output_type: FeatureType | str | None = None,
        activation: str = "gelu",
        dropout: float = 0.0,
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.feature_type = as_feature_type(feature_type, "feature_type")
        self.output_type = self.feature_type if output_type is None else as_feature_type(output_type, "output_type")
        if hidden_dim is None:
            hidden_dim = 4 * self.feature_type.dim
        self.hidden_dim = hidden_dim = check_int(hidden_dim, "hidden_dim", minimum=1)
        check_probability(dropout, "dropout")
        self.net = nn.Sequential(
            nn.Linear(self.feature_type.dim, hidden_dim, bias=bias),
            make_activation(activation),
            nn.Dropout(dropout),
            nn.Linear(hidden_dim, self.output_type.dim, bias=bias),
        )

    def forward(self, x: GeometricTokens | Tensor) -> GeometricTokens | Tensor:
        """Apply the MLP to the canonical features (tokens in, tokens out; tensor in, tensor out)."""
        if isinstance(x, Tensor):
            if x.shape[-1:] != (self.feature_type.dim,):
                raise ValueError(f"x: expected last dim {self.feature_type.dim}, got shape {tuple(x.shape)}")
            return self.net(x)
        check_tokens(x, "x", self.feature_type)
        return x.with_features(self.net(x.features), self.output_type)
