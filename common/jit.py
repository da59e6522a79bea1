"""The one switch between compiled kernels and their readable numpy reference forms.

A kernel is a numba-compiled function that a stage keeps because its benchmark shows it pays
(at least 5 % of the stage's time). Each kernel names its *reference*: the numpy form of the same
contract (same arguments, same results and out-parameters), kept in the package as the readable
statement of the algorithm and as the oracle of the kernel's tests. ``RLSTEER_NO_JIT=1`` in the
environment makes every stage call the references instead, and numba is then never imported (a
start without compiling, for debugging and for machines without a numba wheel).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

NO_JIT: bool = os.environ.get("RLSTEER_NO_JIT", "").strip().lower() not in ("", "0", "false", "no")
"""True when ``RLSTEER_NO_JIT`` asks for the numpy reference forms (read once, at import)."""

_DEFAULTS: dict[str, Any] = {"cache": True, "nogil": True}
"""``cache``: compiled once per machine, loaded from ``__pycache__`` afterwards; ``nogil``: the
process's link threads (zenoh, CAN) keep running while a kernel works."""


def kernel(
    signature: str | None = None, *, reference: Callable[..., Any], **options: Any
) -> Callable[[F], F]:
    """Decorator: the function compiled by numba (``signature`` eagerly, at import), or
    ``reference`` itself when `NO_JIT` is set.

    An explicit signature compiles at import, never in the middle of a run, and makes an array of
    another type or layout a ``TypeError`` instead of a silent second compilation.
    """

    def wrap(fn: F) -> F:
        if NO_JIT:
            return reference  # type: ignore[return-value]
        from numba import njit

        opts = {**_DEFAULTS, **options}
        compiled: Any = njit(signature, **opts)(fn) if signature is not None else njit(**opts)(fn)
        compiled.reference = reference
        return cast(F, compiled)

    return wrap


def helper(**options: Any) -> Callable[[F], F]:
    """Decorator for a small function that kernels call (inlined into them); left as plain Python
    under `NO_JIT`, where no kernel calls it."""

    def wrap(fn: F) -> F:
        if NO_JIT:
            return fn
        from numba import njit

        return cast(F, njit(**{**_DEFAULTS, "inline": "always", **options})(fn))

    return wrap


__all__ = ["NO_JIT", "helper", "kernel"]
