"""Security: checkpoints from strangers, YAML tags, shell strings.

* A pickle checkpoint whose ``__reduce__`` would create a file is refused by every loader
  (``torch.load(weights_only=True)``) with a clear error, and the payload never runs.
* Every YAML loader uses safe loading: a ``!!python/object/apply`` tag is refused, its payload never runs.
* Source scan (AST): every ``torch.load`` passes ``weights_only=True``; no ``yaml.load`` /
  ``unsafe_load`` / ``full_load``; no ``shell=True``, ``os.system``, ``os.popen``, ``subprocess.getoutput``.
"""

from __future__ import annotations

import ast
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

from dynadepth_core.cli.main import main
from dynadepth_core.errors import DynaDepthError
from dynadepth_core.training.checkpoint import FORMAT
from tests.conftest import REPO

PACKAGES = ("dynadepth_core", "dynadepth_ros", "benchmarks")


class _Payload:
    """Unpickling this calls ``open(marker, "w")``: the file appears iff the pickle ran code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Callable[..., Any], tuple[str, str]]:
        return (open, (self.marker, "w"))


def _evil_checkpoint(path: Path, marker: Path) -> Path:
    torch.save({"format": FORMAT, "model_config": {}, "model_state": {}, "meta": _Payload(marker)}, path)
    return path


def test_malicious_checkpoint_is_refused_by_every_loader(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dynadepth_core.estimator import Estimator
    from dynadepth_core.estimator.config import EstimatorConfig
    from dynadepth_core.training.checkpoint import export_inference_checkpoint, load_model, read_checkpoint

    marker = tmp_path / "PWNED"
    evil = _evil_checkpoint(tmp_path / "evil.pt", marker)
    loaders: list[Callable[[], Any]] = [
        lambda: read_checkpoint(evil),
        lambda: load_model(evil),
        lambda: export_inference_checkpoint(evil, tmp_path / "out.pt"),
        lambda: Estimator(EstimatorConfig(checkpoint=str(evil), device="cpu")),
    ]
    for load in loaders:
        with pytest.raises(DynaDepthError, match=r"evil\.pt") as info:
            load()
        assert "weights_only" in str(info.value) or "Unsupported global" in str(info.value), info.value
        assert not marker.exists()
    from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag

    bag = write_toy_bag(tmp_path / "bag", ToyBagSpec(frames=3))
    for argv in (
        ["eval", "--bag", str(bag), "--checkpoint", str(evil), "--no-progress"],
        ["replay", "--bag", str(bag), "--out", str(tmp_path / "replayed"), "--checkpoint", str(evil), "--no-progress"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"dynadepth {argv[0]}: error: cannot load checkpoint {evil}") and "Traceback" not in err
    assert not marker.exists() and not (tmp_path / "replayed").exists()


def test_malicious_checkpoint_error_is_one_line(tmp_path: Path) -> None:
    from dynadepth_core.training.checkpoint import read_checkpoint

    evil = _evil_checkpoint(tmp_path / "evil.pt", tmp_path / "PWNED")
    with pytest.raises(DynaDepthError) as info:
        read_checkpoint(evil)
    assert "\n" not in str(info.value)


YAML_PAYLOAD = "!!python/object/apply:builtins.open ['{marker}', 'w']\n"


def _yaml_loaders(tmp_path: Path) -> dict[str, Callable[[Path], Any]]:
    from dynadepth_core.data.rig import load_rig_yaml
    from dynadepth_core.data.synthetic.rig import load_rig
    from dynadepth_core.data.topic_mapping import load_mapping
    from dynadepth_core.imu.config import load_imu_noise
    from dynadepth_core.training.config import load_config

    return {
        "training config": load_config,
        "rig": load_rig_yaml,
        "synthetic rig": load_rig,
        "topic mapping": load_mapping,
        "imu noise": load_imu_noise,
    }


@pytest.mark.parametrize("nested", [False, True])
def test_yaml_python_tags_are_refused(tmp_path: Path, nested: bool) -> None:
    marker = tmp_path / "PWNED"
    text = YAML_PAYLOAD.format(marker=marker)
    if nested:
        text = "model:\n  height: " + text
    path = tmp_path / "evil.yaml"
    path.write_text(text)
    for name, load in _yaml_loaders(tmp_path).items():
        with pytest.raises(DynaDepthError, match=r"evil\.yaml") as info:
            load(path)
        assert "python/object" in str(info.value) or "constructor" in str(info.value) or "YAML" in str(info.value), (
            name, info.value)
        assert not marker.exists(), name


def test_replay_config_yaml_tag_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    marker = tmp_path / "PWNED"
    cfg = tmp_path / "evil.yaml"
    cfg.write_text(YAML_PAYLOAD.format(marker=marker))
    rc = main(["replay", "--bag", str(tmp_path / "nobag"), "--out", str(tmp_path / "o"), "--config", str(cfg)])
    assert rc == 2 and not marker.exists()
    assert "Traceback" not in capsys.readouterr().err


def _python_files() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py"))


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    if isinstance(node, ast.Name):
        return node.id
    return "?"


def scan_source(text: str, name: str) -> list[str]:
    """Unsafe calls in one Python source: un-safe torch.load / YAML loading, shells, eval/exec, pickle."""
    problems = []
    for call in (n for n in ast.walk(ast.parse(text, name)) if isinstance(n, ast.Call)):
        where, func = f"{name}:{call.lineno}", _dotted(call.func)
        kw = {k.arg: k.value for k in call.keywords}
        if func == "torch.load":
            wo = kw.get("weights_only")
            if not (isinstance(wo, ast.Constant) and wo.value is True):
                problems.append(f"{where}: torch.load without weights_only=True")
        if func in ("yaml.load", "yaml.unsafe_load", "yaml.full_load", "yaml.load_all", "yaml.unsafe_load_all"):
            problems.append(f"{where}: {func} (use yaml.safe_load)")
        if func in ("os.system", "os.popen", "subprocess.getoutput", "subprocess.getstatusoutput"):
            problems.append(f"{where}: {func} runs a shell")
        shell = kw.get("shell")
        if shell is not None and not (isinstance(shell, ast.Constant) and shell.value is False):
            problems.append(f"{where}: {func}(shell=...)")
        if func in ("eval", "exec", "pickle.load", "pickle.loads"):
            problems.append(f"{where}: {func}")
    return problems


def test_source_scan_torch_load_yaml_and_shell() -> None:
    files = _python_files()
    assert len(files) > 50  # the scan sees the code
    problems = [p for path in files for p in scan_source(path.read_text(), str(path.relative_to(REPO)))]
    assert problems == []


def test_scan_catches_what_it_should() -> None:
    """The scanner flags the patterns (a scan that never fires proves nothing)."""
    src = (
        "import os, torch, yaml, subprocess\n"
        "torch.load(p)\ntorch.load(p, weights_only=False)\ntorch.load(p, weights_only=True)\n"
        "yaml.load(s)\nyaml.safe_load(s)\nos.system(c)\nsubprocess.run(c, shell=True)\nsubprocess.run([c])\n"
    )
    problems = scan_source(src, "x.py")
    assert [p.split(":")[1] for p in problems] == ["2", "3", "5", "7", "8"], problems
