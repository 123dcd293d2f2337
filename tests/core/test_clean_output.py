"""Clean logs: progress bars rate-limited off a terminal; no tracer/ONNX warnings when backends build."""

from __future__ import annotations

import importlib.util
import io
import warnings

import pytest
import torch

from dynadepth_core.estimator.fast_backends import make_backend, quiet_graph_build
from dynadepth_core.nets import build_model, preset_config
from dynadepth_core.progress import NON_TTY_INTERVAL_S, progress_bar


def test_progress_bar_off_a_terminal_writes_a_few_lines_not_hundreds() -> None:
    buf = io.StringIO()  # not a terminal (and pytest captures stderr: not one either)
    for _ in progress_bar(range(2000), desc="x", file=buf):
        pass
    assert buf.getvalue().count("\r") <= 3 and "2000/2000" in buf.getvalue()
    assert NON_TTY_INTERVAL_S >= 10
    quiet = io.StringIO()
    for _ in progress_bar(range(10), file=quiet, enabled=False):
        pass
    assert quiet.getvalue() == ""


def test_synthetic_rendering_progress_is_rate_limited_off_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    from dynadepth_core.data.synthetic.drive import DriveConfig, SyntheticDrive

    drive = SyntheticDrive(DriveConfig(frames=8, width=16, height=8))
    assert sum(1 for _ in drive.frames(progress=True)) == 8
    err = capsys.readouterr().err  # captured: not a terminal (a plain tqdm bar redraws every 0.1 s)
    assert err.count("\r") <= 3 and "8/8" in err, err


class _ShapeChecked(torch.nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != 4:  # a Python shape check: TracerWarning when traced
            raise ValueError("bad")
        return x * 2


def test_quiet_graph_build_hides_tracer_warnings_unless_debug(monkeypatch: pytest.MonkeyPatch) -> None:
    x = torch.ones(1, 4)
    monkeypatch.delenv("DYNADEPTH_DEBUG", raising=False)
    with warnings.catch_warnings(record=True) as loud:
        warnings.simplefilter("always")
        torch.jit.trace(_ShapeChecked(), (x,), check_trace=False)
    assert any(issubclass(w.category, torch.jit.TracerWarning) for w in loud)  # the test can fail
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with quiet_graph_build():
            torch.jit.trace(_ShapeChecked(), (x,), check_trace=False)
    assert not seen
    monkeypatch.setenv("DYNADEPTH_DEBUG", "1")  # what `dynadepth --debug` sets
    with warnings.catch_warnings(record=True) as debug:
        warnings.simplefilter("always")
        with quiet_graph_build():
            torch.jit.trace(_ShapeChecked(), (x,), check_trace=False)
    assert any(issubclass(w.category, torch.jit.TracerWarning) for w in debug)


@pytest.mark.parametrize("backend", ["jit_fp32", "ort_fp32"])
def test_building_the_eval_backends_warns_nothing(backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
    if backend == "ort_fp32" and importlib.util.find_spec("onnxruntime") is None:
        pytest.skip("onnxruntime not installed")
    monkeypatch.delenv("DYNADEPTH_DEBUG", raising=False)
    torch.manual_seed(0)
    model = build_model(preset_config("cpu")).eval()
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        depth_fn, _ = make_backend(backend, model, (64, 96))
    noisy = [w for w in seen if "torch" in str(w.filename)]  # tracer, exporter and deprecation notes alike
    assert not noisy, [str(w.message)[:100] for w in noisy]
    assert depth_fn(torch.rand(1, 3, 64, 96)).shape[-2:] == (64, 96)
