"""Parameter tuples bound once as flat float64 arrays, for the kernels a real-time tick calls.

Passed to a kernel, a parameter NamedTuple is converted field by field on every call (the
controller's 59 fields cost ~8 us, the plant's ~4.4 us), and the dispatch of anything but
arrays and scalars leaves objects behind in numba's dispatcher now and then. So a tick's
kernels take `flatten(params)`, made once per program, and rebuild the tuple inside
(`unflattener(prototype)`), where it costs a few loads.

Both walk the tuple's fields, whatever they are: a float, an int, a bool, a tuple of them or
a NamedTuple of them, to any depth; a field added to a parameter tuple is carried along. The
prototype fixes the layout (each field's kind, each tuple's length), and every instance bound
against it must share it: `flatten` checks the length, `unflattener` names each field's place.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ppam_core.jit import kernel


def _is_named(value: Any) -> bool:
    return isinstance(value, tuple) and hasattr(value, "_fields")


def _leaves(value: Any, out: list[float]) -> None:
    if isinstance(value, tuple):
        for item in value:
            _leaves(item, out)
    else:
        out.append(float(value))


def flat_size(prototype: Any) -> int:
    out: list[float] = []
    _leaves(prototype, out)
    return len(out)


def flatten(params: Any, out: np.ndarray | None = None) -> np.ndarray:
    """The tuple's leaves, depth first, as float64 (a bool as 0/1); into `out` when given (in
    place: a running tick sees new gains at its next call)."""
    leaves: list[float] = []
    _leaves(params, leaves)
    if out is None:
        return np.array(leaves, dtype=np.float64)
    if out.shape != (len(leaves),):
        raise ValueError(f"{type(params).__name__}: {len(leaves)} leaves, the bound array holds {out.shape}")
    out[:] = leaves
    return out


def _source(value: Any, names: dict[str, type], cursor: list[int]) -> str:
    """The expression that rebuilds `value`'s kind of field from a[cursor...]."""
    if _is_named(value):
        cls = type(value)
        names[f"_{cls.__name__}"] = cls
        return f"_{cls.__name__}({', '.join(_source(v, names, cursor) for v in value)})"
    if isinstance(value, tuple):
        items = [_source(v, names, cursor) for v in value]
        return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"
    i = cursor[0]
    cursor[0] += 1
    if isinstance(value, bool | np.bool_):
        return f"a[{i}] != 0.0"
    if isinstance(value, int | np.integer):
        return f"int(a[{i}])"
    return f"a[{i}]"


def unflattener(prototype: Any):  # noqa: ANN201 - a compiled function
    """A kernel (inlined where called) that rebuilds a tuple of `prototype`'s layout from its
    `flatten`ed array: `unflatten(a) -> the NamedTuple`."""
    names: dict[str, Any] = {}
    body = _source(prototype, names, [0])
    namespace: dict[str, Any] = dict(names)
    exec(f"def unflatten(a):\n    return {body}\n", namespace)  # noqa: S102 - source built from the fields above
    return kernel(inline="always", cache=False)(namespace["unflatten"])
