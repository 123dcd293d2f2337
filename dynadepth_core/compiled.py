"""A function compiled by ``torch.compile`` at its first call, or the function itself where compiling fails.

Training's ``run.compile_losses`` compiles the photometric error and the warps' geometry (docs/TRAINING.md). On a
machine without a working C++ toolchain inductor cannot build its CPU kernels; instead of stopping the run, the
first failure warns once, naming the fix, and the eager function (the same values, slower) is used from then on.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import torch

__all__ = ["CompiledOrEager"]


class CompiledOrEager:
    """``fn`` through ``torch.compile(fn, dynamic=False)``, built lazily; after a compiled call fails where ``fn``
    itself succeeds, ``fn`` from then on, with one warning. An error that ``fn`` raises on its own (bad input) is
    raised as usual and leaves the compiled path on."""

    def __init__(self, fn: Callable[..., Any], what: str) -> None:
        self.fn = fn
        self.what = what
        self._compiled: Callable[..., Any] | None = None
        self.failed: str | None = None

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self.failed is not None:
            return self.fn(*args, **kwargs)
        if self._compiled is None:
            self._compiled = torch.compile(self.fn, dynamic=False)
        try:
            return self._compiled(*args, **kwargs)
        except Exception as err:  # inductor raises many types (no compiler, a failed build, ...)
            out = self.fn(*args, **kwargs)  # raises the function's own error (bad input): compiling stays on
            self.failed = f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
            warnings.warn(
                f"torch.compile of {self.what} failed ({self.failed[:300]}); running it eagerly (the same values, "
                "slower). Install a C++ compiler (g++) for inductor, or set run.compile_losses: false to silence this",
                RuntimeWarning, stacklevel=2,
            )
            return out
