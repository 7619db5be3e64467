"""The one place where user inputs become the float32 C-contiguous arrays the Rust
core takes; shape problems raise `ShapeError` naming the argument."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav.errors import InvalidValueError, ShapeError

FloatArray = npt.NDArray[np.float32]


def as_f32(
    name: str,
    value: Any,
    shape: Sequence[int | None] | None = None,
    *,
    finite: bool = False,
    describe: str | None = None,
) -> FloatArray:
    """`value` as a float32 C-contiguous array, checked against `shape`
    (None entries match any length). Fast path: already-conforming arrays pass
    through without a copy."""
    if not (
        isinstance(value, np.ndarray) and value.dtype == np.float32 and value.flags.c_contiguous
    ):
        try:
            # Values beyond float32 become inf here and fail the finiteness checks.
            with np.errstate(over="ignore", invalid="ignore"):
                array = np.ascontiguousarray(value, dtype=np.float32)
        except (TypeError, ValueError) as error:
            raise ShapeError(
                f"{name}: expected a float array, got {type(value).__name__}"
            ) from error
    else:
        array = value
    if shape is not None:
        ok = array.ndim == len(shape) and all(
            want is None or want == got for want, got in zip(shape, array.shape, strict=True)
        )
        if not ok:
            expected = (
                describe or "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
            )
            raise ShapeError(f"{name}: expected shape {expected}, got {array.shape}")
    if finite and not np.isfinite(array).all():
        index = int(np.flatnonzero(~np.isfinite(array.ravel()))[0])
        raise InvalidValueError(
            f"{name}: must be finite, found {array.ravel()[index]} at flat index {index}"
        )
    return array
