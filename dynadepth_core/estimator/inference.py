"""Model loading and the inference paths of the estimator (issue #9).

Paths (``EstimatorConfig.precision`` / ``backend``):
  fp32 eager   the baseline: contiguous NCHW float32.
  bf16         CPU: ``torch.autocast("cpu", torch.bfloat16)`` + channels_last weights/inputs; fast
               on CPUs with AMX or avx512_bf16 (oneDNN uses them), merely emulated elsewhere.
  fp16         CUDA: ``torch.autocast("cuda", torch.float16)`` + channels_last.
  auto         bf16 on a CPU with AMX/avx512_bf16, fp16 on CUDA, fp32 otherwise.
  backend=auto     CPU: jit with bf16, onnxruntime with fp32; CUDA: eager (the default; eager if
                   building the graph fails).
  backend=compile  wraps the net calls in ``torch.compile`` (first frames are slow: compilation).
  backend=jit      TorchScript trace + freeze (fp32, or bf16 weights converted once with fp32 heads).
  backend=onnxruntime  ONNX Runtime, CPU, float32 (``estimator.fast_backends``; docs/PERFORMANCE.md).
Under bf16/fp16 the output heads run in float32 (``fast_backends.keep_heads_fp32``: the
output convolutions marked ``fast_backends.FP32_HEAD``).
Outputs are always cast back to float32 (depth) / float64 (pose, covariance) so the filter and the
published messages never see reduced precision.

Preprocessing avoids Python loops and per-frame allocation: ``cv2.resize`` writes into a
preallocated uint8 buffer, which is copied into one of two preallocated float tensors (frame k and
k+1 alternate, so the previous frame is kept for the pose net without copying).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib.util
import os
import weakref
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from dynadepth_core.estimator import fast_backends
from dynadepth_core.estimator.config import RANDOM_CHECKPOINT, EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorConfigError, EstimatorError, EstimatorInputError
from dynadepth_core.estimator.fast_backends import keep_heads_fp32


@functools.lru_cache(maxsize=1)
def cpu_has_fast_bf16() -> bool:
    """True on CPUs with native bf16 matmul (AMX or avx512_bf16), from /proc/cpuinfo or torch."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
        if "amx_bf16" in flags or "avx512_bf16" in flags:
            return True
    except OSError:
        pass
    try:
        return torch.backends.cpu.get_cpu_capability() in ("AVX512_BF16", "AMX")
    except AttributeError:  # older torch
        return False


def resolve_device(name: str) -> torch.device:
    """``auto`` | ``cpu`` | ``cuda`` -> a torch device (``cuda`` without a GPU is an error)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise EstimatorConfigError("device 'cuda' requested but torch sees no CUDA GPU; use device 'cpu' or 'auto'")
    return torch.device(name)


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask on Linux, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def resolve_parallel_nets(name: str, device: torch.device) -> bool:
    """``auto`` | ``parallel`` | ``serial`` -> run the pose net in a second thread beside the depth net.

    ``auto``: on the CPU when at least twice torch's intra-op threads cores are available (each net
    then has its own cores: 2 cores with 1 torch thread, the node's default on a 2-core machine).
    On CUDA the kernels are queued on one stream anyway: off.
    """
    if name == "serial" or device.type != "cpu":
        return False
    if name == "parallel":
        return True
    return 2 * torch.get_num_threads() <= available_cores()


def _auto_backend(model: nn.Module, device: torch.device, dtype: torch.dtype) -> tuple[str, str]:
    """``backend: auto`` -> (backend, note). Measured in the node (docs/PERFORMANCE.md): on the CPU the
    frozen TorchScript graph with bf16 weights is the fastest bf16 path (AMX), ONNX Runtime the fastest
    fp32 path (CPUs without fast bf16: 1.5-2x eager, 1.2-1.5x jit); eager (autocast fp16) on CUDA.

    Only our own nets are traced or exported: a trace silently freezes Python-side control flow, so
    any other module (a test stub, a user's model) stays eager.
    """
    from dynadepth_core.nets import DynaDepthModel

    if device.type != "cpu":
        return "eager", "auto -> eager"
    if not isinstance(model, DynaDepthModel):
        return "eager", "auto -> eager (not a DynaDepthModel)"
    if dtype == torch.float32 and importlib.util.find_spec("onnxruntime") is not None:
        return "onnxruntime", "auto -> onnxruntime"
    return "jit", "auto -> jit"


def resolve_precision(name: str, device: torch.device) -> torch.dtype:
    """``auto`` | ``fp32`` | ``bf16`` | ``fp16`` -> the compute dtype on ``device``."""
    if name == "auto":
        if device.type == "cuda":
            return torch.float16
        return torch.bfloat16 if cpu_has_fast_bf16() else torch.float32
    if name == "fp16" and device.type != "cuda":
        raise EstimatorConfigError("precision 'fp16' needs device 'cuda'; on CPU use 'bf16' or 'fp32'")
    return {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}[name]


def load_estimator_model(
    config: EstimatorConfig, device: torch.device
) -> tuple[torch.nn.Module, tuple[int, int], dict]:
    """The model named by ``config.checkpoint`` on ``device``, in eval mode, its input size and meta.

    ``None`` = the shipped checkpoint; ``"random"`` = ``build_model`` of ``config.random_preset``
    seeded with ``config.seed`` (no file needed).
    """
    from dynadepth_core import nets
    from dynadepth_core.training import checkpoint as ckpt

    meta: dict = {}
    if config.checkpoint == RANDOM_CHECKPOINT:
        size_kw = {"height": config.input_size[0], "width": config.input_size[1]} if config.input_size else {}
        model_cfg = nets.preset_config(config.random_preset, **size_kw)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            model = nets.build_model(model_cfg)
        meta = {"checkpoint": RANDOM_CHECKPOINT, "seed": config.seed}
    else:
        path = Path(config.checkpoint) if config.checkpoint else Path(ckpt.default_checkpoint_path())
        if not path.is_file():
            raise EstimatorConfigError(
                f"checkpoint {path} does not exist; pass an existing .pt file (or 'random' for an untrained model)"
            )
        model, model_cfg, meta = ckpt.load_model(path, device)
        meta = dict(meta or {})
        meta.setdefault("checkpoint", str(path))
    size = config.input_size or (int(model_cfg.height), int(model_cfg.width))
    set_model_input_size(model, size)
    model = model.to(device).eval()
    return model, size, meta


def set_model_input_size(model: nn.Module, size: tuple[int, int]) -> None:
    """Run a DynaDepthModel's (fully convolutional) nets at ``size`` (H, W) instead of its trained size.

    ``DynaDepthModel`` resizes any input to ``cfg.height x cfg.width``; without this a different
    ``input_size`` would be resized twice. Depth then follows the new resolution (metric depth is
    per pixel and the intrinsics are rescaled with the image, so the scale is preserved to the
    extent the nets generalise across resolutions).
    """
    cfg: Any = getattr(model, "cfg", None)
    if not (dataclasses.is_dataclass(cfg) and not isinstance(cfg, type) and hasattr(cfg, "height")):
        return
    height, width = getattr(cfg, "height", None), getattr(cfg, "width", None)
    if (height, width) != tuple(size):
        setattr(model, "cfg", dataclasses.replace(cfg, height=int(size[0]), width=int(size[1])))  # noqa: B010


class ModelRunner:
    """Runs the depth, pose and velocity/gravity nets on preprocessed frames, on one inference path.

    model: a ``DynaDepthModel`` (``predict_depth``, ``pose``, ``velocity_gravity``); input_size (H, W).
    """

    def __init__(
        self,
        model: torch.nn.Module,
        input_size: tuple[int, int],
        device: torch.device,
        dtype: torch.dtype,
        channels_last: bool | None = None,
        backend: str = "eager",
        parallel_nets: str = "serial",
    ) -> None:
        self.model = model
        # the pose net wants its second image turned into the first's orientation by the gyro
        self.pose_derotate = bool(getattr(getattr(model, "cfg", None), "pose_derotate", False))
        # a focal-normalised depth net predicts a canonical camera's depth: metric = that x (fx/W) / this
        self.focal_ref = float(getattr(getattr(model, "cfg", None), "focal_ref_over_width", 0.0) or 0.0)
        self.height, self.width = int(input_size[0]), int(input_size[1])
        self.device = device
        self.dtype = dtype
        self.channels_last = (dtype != torch.float32) if channels_last is None else bool(channels_last)
        self.memory_format = torch.channels_last if self.channels_last else torch.contiguous_format
        self.backend_note = ""
        if backend == "auto":
            backend, self.backend_note = _auto_backend(model, device, dtype)
        self.backend = backend
        if backend == "onnxruntime":  # ONNX Runtime runs float32 (its CPU convolutions have no bf16)
            self.dtype = dtype = torch.float32
        fast = None
        if backend in ("jit", "onnxruntime"):
            if device.type != "cpu":
                raise EstimatorError(f"backend {backend!r} runs on the CPU only; use backend 'eager' on {device}")
            name = "ort_fp32" if backend == "onnxruntime" else ("jit_bf16_weights" if dtype == torch.bfloat16
                                                               else "jit_fp32")
            model.eval()
            try:
                fast = fast_backends.make_backend(name, model, (self.height, self.width))  # type: ignore[arg-type]  # own copies, built before any patching
            except Exception as err:  # tracing/export can fail on a custom model: auto falls back, explicit says so
                if not self.backend_note:
                    raise EstimatorError(f"backend {backend!r} could not be built ({type(err).__name__}: {err}); "
                                         "use backend 'eager'") from err
                self.backend_note = f"auto -> eager ({backend} failed: {type(err).__name__}: {str(err)[:200]})"
                self.backend = backend = "eager"
            else:
                dtype = torch.float32  # no autocast around these graphs: they carry their own precision
        self.model.to(device=device, memory_format=self.memory_format)  # type: ignore[call-overload]
        self.model.eval()
        self.fp32_heads = keep_heads_fp32(model) if dtype != torch.float32 else 0
        self._autocast = dtype != torch.float32
        self._resized = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._slots = [
            torch.empty((1, 3, self.height, self.width), device=device).contiguous(memory_format=self.memory_format)
            for _ in range(2)
        ]
        self._slot = 0
        # canonical depth of a focal-normalised model (depth() applies the factor), metric depth of any other
        self._depth_fn: Callable[..., Any] = getattr(model, "predict_canonical_depth", None) or model.predict_depth  # type: ignore[assignment]
        self._pose_fn: Callable[..., Any] = model.pose  # type: ignore[assignment]
        self._pose_vg_fn: Callable[..., Any] = getattr(model, "pose_with_vg", self._pose_fn)
        cfg = getattr(model, "cfg", None)
        self.has_vg = cfg is None or getattr(cfg, "vg_net", "separate") != "none"
        self.shared_vg = cfg is not None and getattr(cfg, "vg_net", "") == "shared"
        if fast is not None:
            depth_fast, pose_fast = fast
            self._depth_fn = depth_fast
            self._pose_fn = lambda a, b: _pose_output(*pose_fast(a, b))
        self._pool: ThreadPoolExecutor | None = None
        if resolve_parallel_nets(parallel_nets, device):
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pose_net")
            weakref.finalize(self, self._pool.shutdown, wait=False)
        if backend == "compile":
            try:
                self._depth_fn = torch.compile(self._depth_fn)
                self._pose_fn = torch.compile(self._pose_fn)
            except Exception as err:  # torch.compile raises many types (missing compiler, ...)
                raise EstimatorError(f"torch.compile failed ({err}); use backend 'eager'") from err

    @property
    def parallel(self) -> bool:
        """True when the pose net runs in a second thread beside the depth net (``parallel_nets``)."""
        return self._pool is not None

    @property
    def precision_name(self) -> str:
        """``fp32`` | ``bf16`` | ``fp16``."""
        return {torch.float32: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}[self.dtype]

    @contextlib.contextmanager
    def _context(self) -> Iterator[None]:
        with torch.inference_mode():
            if not self._autocast:
                yield
            else:
                with torch.autocast(self.device.type, dtype=self.dtype):
                    yield

    def preprocess(self, image: np.ndarray) -> torch.Tensor:
        """(H, W, 3) uint8 RGB -> (1, 3, h, w) float [0, 1] on the device (one of two reused buffers).

        Downscaling uses INTER_AREA (anti-aliased), upscaling INTER_LINEAR.
        """
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise EstimatorInputError(f"image must be (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
        h0, w0 = image.shape[:2]
        if (h0, w0) == (self.height, self.width):
            np.copyto(self._resized, image)
        else:
            interp = cv2.INTER_AREA if h0 * w0 > self.height * self.width else cv2.INTER_LINEAR
            cv2.resize(image, (self.width, self.height), dst=self._resized, interpolation=interp)
        self._slot ^= 1
        buf = self._slots[self._slot]
        with torch.inference_mode():
            src = torch.from_numpy(self._resized).to(self.device, non_blocking=True).permute(2, 0, 1)[None]
            buf.copy_(src).mul_(1.0 / 255.0)
        return buf

    def depth(self, img: torch.Tensor, fx_over_w: float | None = None) -> torch.Tensor:
        """img (1, 3, h, w) -> depth (1, 1, h, w) float32 metres on the device.

        ``fx_over_w``: the camera's focal length over its image width (resolution-free), which a
        focal-normalised model (:attr:`focal_ref` > 0) needs; others ignore it."""
        with self._context():
            depth = self._depth_fn(img).float()
        if self.focal_ref > 0.0:
            if fx_over_w is None or not fx_over_w > 0.0:
                raise EstimatorError(f"this model's depth is focal-normalised (focal_ref_over_width {self.focal_ref}): "
                                     f"pass the camera's fx / width, got {fx_over_w}")
            depth = depth * (float(fx_over_w) / self.focal_ref)
        return depth

    def pose(
        self, img_a: torch.Tensor, img_b: torch.Tensor, with_vg: bool = False,
        rotation: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """Pose net on (a, b), estimating ``T_a_b``; optionally the velocity/gravity nets too.

        ``rotation``: ``(K (3, 3) at the input size, R_ab (3, 3))``, the gyro's rotation ``R_{c_a c_b}``
        over the interval, which a ``pose_derotate`` model needs (:attr:`pose_derotate`; others ignore it).
        Returns phi (3,) rad, trans (3,) m, cov (6, 6) [rot, trans] and, when ``with_vg`` and the
        model has the heads, ``(v (3,) m/s, g (3,) m/s^2)`` of the IMU in c_a axes; float64 numpy.
        """
        vg: tuple[np.ndarray, np.ndarray] | None = None
        if self.pose_derotate:
            if rotation is None:
                raise EstimatorError("this model's pose net takes gyro-derotated pairs: pass rotation=(K, R_ab)")
            K, R = (torch.as_tensor(np.asarray(x, np.float32), device=img_b.device)[None] for x in rotation)
            img_a, img_b = self.model.pose_pair(img_a, img_b, K, R)  # type: ignore[operator]
        with self._context():
            if with_vg and self.has_vg and self.shared_vg:
                out, raw = self._pose_vg_fn(img_a, img_b)
                v, g = self.model.vg_from_raw(raw.float())  # type: ignore[operator]
                vg = (_np3(v), _np3(g))
            else:
                out = self._pose_fn(img_a, img_b)
                if with_vg and self.has_vg:
                    v, g = self.model.velocity_gravity(img_a, img_b)  # type: ignore[operator]
                    vg = (_np3(v), _np3(g))
        cov = out.cov.float().reshape(6, 6).cpu().numpy().astype(np.float64)
        return _np3(out.phi), _np3(out.trans), 0.5 * (cov + cov.T), vg

    def pose_async(
        self, img_a: torch.Tensor, img_b: torch.Tensor, with_vg: bool = False,
        rotation: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]]:
        """Start :meth:`pose`; returns a function giving its result (its exception, if it failed).

        With ``parallel`` the pose net runs now in the runner's second thread, so it overlaps the
        depth net the caller runs next; otherwise it runs when the result is asked for.
        """
        if self._pool is None:
            return functools.partial(self.pose, img_a, img_b, with_vg, rotation)
        return self._pool.submit(self.pose, img_a, img_b, with_vg, rotation).result

    def run_async(self, fn: Callable[..., Any], *args: Any) -> Callable[[], Any]:
        """``fn(*args)`` in the runner's second thread after what was queued there (the pose net), or
        when the result is asked for without ``parallel``; returns a function giving its result."""
        if self._pool is None:
            return functools.partial(fn, *args)
        return self._pool.submit(fn, *args).result

    def depth_to_numpy(
        self, depth: torch.Tensor, out_size: tuple[int, int] | None, max_depth_m: float | None
    ) -> np.ndarray:
        """depth (1, 1, h, w) -> (H, W) float32 numpy at ``out_size`` (bilinear), NaN where invalid."""
        with torch.inference_mode():
            if out_size is not None and tuple(out_size) != (self.height, self.width):
                depth = F.interpolate(depth, size=tuple(out_size), mode="bilinear", align_corners=False)
            arr = depth[0, 0].to("cpu", torch.float32).numpy()
        if not arr.flags.writeable or not arr.flags.c_contiguous:
            arr = np.array(arr, dtype=np.float32, order="C")
        bad = ~np.isfinite(arr) | (arr <= 0)
        if max_depth_m is not None:
            bad |= arr > max_depth_m
        if bad.any():
            if max_depth_m is not None:  # the cap must not reach the tensor: it may be converted again
                arr = arr.copy()  # (uncapped, e.g. to scale it first: estimator online_scale)
            arr[bad] = np.nan  # otherwise in place: invalid stays invalid, the output is fresh every frame
        return arr


def _pose_output(phi: torch.Tensor, trans: torch.Tensor, cov: torch.Tensor) -> Any:
    from dynadepth_core.nets import PoseOutput

    return PoseOutput(phi=phi, trans=trans, cov=cov)


def _np3(x: torch.Tensor) -> np.ndarray:
    """(1, 3) tensor -> (3,) float64 numpy."""
    return x.detach().float().reshape(3).cpu().numpy().astype(np.float64)
