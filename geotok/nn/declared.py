"""The ``input_types`` / ``output_types`` declarations of the layers, written once."""

from __future__ import annotations

from typing import Any, ClassVar

__all__ = ["DeclaredTypes"]


class DeclaredTypes:
    """Mixin: ``input_types`` and ``output_types`` read from the layer's own attributes.

    A layer names the attributes that hold its types, one per positional input and one for the
    output; :func:`geotok.testing.assert_equivariant` reads the two properties to infer how each
    input and the output transform (the protocol :class:`geotok.testing.DeclaresFeatureTypes`).

    Example::

        class MyLayer(DeclaredTypes, nn.Module):
            input_type_attributes = ("query_type", "key_type")
            output_type_attribute = "output_type"

    Attributes:
        input_type_attributes: names of the attributes holding the input types (default
            ``("feature_type",)``).
        output_type_attribute: name of the attribute holding the output type (default
            ``"feature_type"``).
    """

    input_type_attributes: ClassVar[tuple[str, ...]] = ("feature_type",)
    output_type_attribute: ClassVar[str] = "feature_type"

    @property
    def input_types(self) -> tuple[Any, ...]:
        """Declared input types, one per positional input (for :func:`geotok.testing.assert_equivariant`)."""
        return tuple(getattr(self, name) for name in self.input_type_attributes)

    @property
    def output_types(self) -> Any:
        """Declared output type."""
        return getattr(self, self.output_type_attribute)
