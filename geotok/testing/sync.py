"""Count the calls that would synchronise host and device during a piece of code.

On a GPU, every operation that hands a tensor's *value* to Python (``bool(x)``, ``float(x)``,
``x.item()``, ``x.tolist()``) or whose output shape depends on the values (``torch.nonzero``,
``x[mask]``, ``torch.unique``, ...) waits for the device to finish its queue: a forward pass that
does one per layer runs at the speed of the slowest launch. :func:`count_host_syncs` records them
with a :class:`~torch.overrides.TorchFunctionMode`, on any device (a CPU run finds the same calls
a GPU run would wait on), and :func:`assert_no_host_sync` fails with the call sites::

    from geotok.testing import assert_no_host_sync

    assert_no_host_sync(layer, tokens)      # raises AssertionError listing each site

Only calls that reach torch's function dispatch are seen (a ``.cpu()`` copy is not counted;
``tensor.shape`` is static and never synchronises), and none made inside compiled code.
"""

from __future__ import annotations

import traceback
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import torch
from torch import Tensor
from torch.overrides import TorchFunctionMode

__all__ = ["SYNCHRONISING_CALLS", "HostSyncCount", "count_host_syncs", "assert_no_host_sync"]

#: names of the tensor methods and torch functions that read device values on the host
SYNCHRONISING_CALLS: frozenset[str] = frozenset(
    {
        # a value handed to Python
        "__bool__", "__float__", "__int__", "__index__", "__complex__", "item", "tolist", "numpy",
        "is_nonzero", "equal", "allclose",
        # an output shape that depends on the values
        "nonzero", "argwhere", "masked_select", "unique", "unique_consecutive", "bincount",
    }
)


@dataclass
class HostSyncCount:
    """What :func:`count_host_syncs` recorded.

    Attributes:
        calls: number of calls per name (``{"__bool__": 53, ...}``).
        sites: number of calls per ``"name at file:line"`` of the innermost frame outside torch.
    """

    calls: Counter = field(default_factory=Counter)
    sites: Counter = field(default_factory=Counter)

    @property
    def total(self) -> int:
        """All recorded calls."""
        return sum(self.calls.values())

    def summary(self, limit: int = 20) -> str:
        """The counts and the most frequent call sites, one per line."""
        lines = [f"{self.total} host-device synchronisation(s): " + ", ".join(f"{n} {k}" for k, n in self.calls.most_common())]
        lines += [f"  {n} x {site}" for site, n in self.sites.most_common(limit)]
        return "\n".join(lines)


def _name(func: Any) -> str:
    return getattr(func, "__name__", "") or str(func)


def _is_sync(name: str, args: tuple, kwargs: dict) -> bool:
    if name in SYNCHRONISING_CALLS:
        return True
    if name == "__getitem__" and len(args) > 1:  # x[mask] with a boolean tensor mask
        index = args[1] if isinstance(args[1], tuple) else (args[1],)
        return any(isinstance(i, Tensor) and i.dtype == torch.bool for i in index)
    if name == "repeat_interleave":  # tensor repeats without output_size
        repeats = args[1] if len(args) > 1 else kwargs.get("repeats")
        return isinstance(repeats, Tensor) and kwargs.get("output_size") is None
    return False


def _site() -> str:
    for frame in reversed(traceback.extract_stack()):
        path = frame.filename.replace("\\", "/")
        if "/torch/" not in path and not path.endswith("geotok/testing/sync.py"):
            return f"{frame.filename}:{frame.lineno} ({frame.name})"
    return "?"


class _SyncCounter(TorchFunctionMode):
    def __init__(self, record: HostSyncCount) -> None:
        super().__init__()
        self.record = record

    def __torch_function__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        kwargs = kwargs or {}
        name = _name(func)
        if _is_sync(name, args, kwargs):
            self.record.calls[name] += 1
            self.record.sites[f"{name} at {_site()}"] += 1
        return func(*args, **kwargs)


@contextmanager
def count_host_syncs() -> Iterator[HostSyncCount]:
    """Record the calls that would synchronise host and device inside the ``with`` block.

    Yields:
        a :class:`HostSyncCount`, filled when the block runs.

    Example::

        with count_host_syncs() as syncs:
            model.sample(observation)
        assert syncs.total == 0, syncs.summary()
    """
    record = HostSyncCount()
    with _SyncCounter(record):
        yield record


def assert_no_host_sync(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Call ``fn(*args, **kwargs)`` and fail if it synchronised host and device.

    Returns:
        what ``fn`` returned.

    Raises:
        AssertionError: with :meth:`HostSyncCount.summary` (counts and call sites).
    """
    with count_host_syncs() as syncs:
        out = fn(*args, **kwargs)
    if syncs.total:
        raise AssertionError(f"{getattr(fn, '__qualname__', fn)!s}: expected no host-device synchronisation, got "
                             + syncs.summary())
    return out
