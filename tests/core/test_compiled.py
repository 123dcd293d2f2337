"""CompiledOrEager: torch.compile at the first call, the eager function with one warning where compiling fails."""

from __future__ import annotations

import pytest
import torch

import dynadepth_core.compiled as compiled_mod
from dynadepth_core.compiled import CompiledOrEager


def _f(x: torch.Tensor) -> torch.Tensor:
    return (x * 2.0).sin()


def test_compiles_and_matches_the_function() -> None:
    fn = CompiledOrEager(_f, "f")
    x = torch.linspace(0, 1, 64)
    torch.testing.assert_close(fn(x), _f(x))
    assert fn.failed is None


def test_a_failed_compile_warns_once_and_runs_eagerly(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*_a: object, **_k: object) -> object:
        def raise_(*_b: object, **_c: object) -> object:
            raise RuntimeError("no C++ compiler found\\nmore")
        return raise_

    monkeypatch.setattr(compiled_mod.torch, "compile", broken)
    fn = CompiledOrEager(_f, "f")
    x = torch.linspace(0, 1, 8)
    with pytest.warns(RuntimeWarning, match="torch.compile of f failed .*no C.. compiler.*run.compile_losses: false"):
        out = fn(x)
    torch.testing.assert_close(out, _f(x))
    assert fn.failed is not None and "RuntimeError" in fn.failed
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        torch.testing.assert_close(fn(x), _f(x))  # eager from now on, no second warning


def test_an_error_of_the_function_itself_is_raised_and_compiling_stays_on() -> None:
    import warnings

    fn = CompiledOrEager(lambda x: x.reshape(3, 5), "g")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(RuntimeError, match="invalid for input of size 7"):
            fn(torch.zeros(7))
    assert fn.failed is None
    assert fn(torch.zeros(15)).shape == (3, 5)
