"""A single-layer LSTM with a hand-written backward, for training.

Why: at our sizes (hidden 64 over ~850 sequences × 16 steps in the encoder, hidden 128 over 128 × 25
steps in the decoder) the training step is bound by per-step overheads, not by FLOPs: oneDNN's LSTM
backward and autograd's graph of a written-out loop both spend most of their time outside the
matrix products. Two choices make this one faster:

- the state is kept transposed, (H, N): each gate is then a contiguous block of the (4H, N) gate
  matrix, and every element-wise op runs on contiguous memory (4× faster here than on the strided
  column slices of an (N, 4H) matrix);
- the backward is written by hand: per step one ``addmm`` for the state gradient, one for the
  recurrent weight gradient (accumulated while the step's data is in cache) and a dozen small
  element-wise ops; no autograd graph over the steps.

The recurrence itself runs in ``lstm_fused.cpp`` where it can be built (``fused_kernel``: once per
machine, by torch's extension builder in a private folder, ~30 s): the same math with each step's
element-wise work in one vectorised pass, 1.2–1.4× faster per training step on 2 cores
(``benchmarks/bench_lstm.py``). Where no compiler is found, ``TRAJPOOL_FUSED_LSTM=0`` is set, the
dtype is not float32 or an input is inf or NaN, the Python loops below run (the tests check both
against ``nn.LSTM``).

The input projection ``W_ih · x + b`` is left to the caller (ordinary autograd): computed for all
steps at once, or once for a constant input (the decoder, whose input is the same at all 25 steps).
Used on CPU only (on CUDA, cuDNN's fused LSTM is the fast path). Under bfloat16 autocast the
training recurrence stays float32. The parameters stay those of an ``nn.LSTM`` (gate order i, f, g,
o), so checkpoints keep the standard names and inference can use the fused kernel on the same weights.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import platform
import shutil
import sys
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn
from torch.autograd.function import once_differentiable

log = logging.getLogger(__name__)
FUSED_SOURCE = Path(__file__).with_name("lstm_fused.cpp")
FUSED_ENV = "TRAJPOOL_FUSED_LSTM"  # "0": never build or use the fused kernel (the Python path below)
FUSED_CFLAGS = ["-O3", "-march=native", "-ffast-math", "-fopenmp"]


def _isa_tag() -> str:
    """A short hash of this CPU's instruction-set flags: the kernel is built with -march=native, so a
    build is only reused on a CPU with the same flags (a shared home on two kinds of machine)."""
    flags = platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                flags += line
                break
    except OSError:
        pass
    return hashlib.sha1(flags.encode()).hexdigest()[:8]


def _kernel_path() -> tuple[str, Path]:
    """The module name and the cached ``.so`` of this source, these flags, this torch, this Python and
    this CPU (``TORCH_EXTENSIONS_DIR``, else ``~/.cache/trajpool``)."""
    key = hashlib.sha1()
    for part in (FUSED_SOURCE.read_bytes(), " ".join(FUSED_CFLAGS).encode(), torch.__version__.encode(),
                 sys.version.encode(), _isa_tag().encode()):
        key.update(part)
    name = f"trajpool_lstm_fused_{key.hexdigest()[:12]}"
    root = Path(os.environ.get("TORCH_EXTENSIONS_DIR") or Path.home() / ".cache" / "trajpool")
    return name, root / f"{name}.so"


def _import_kernel(name: str, path: Path) -> Any:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@lru_cache(maxsize=1)
def fused_kernel() -> Any | None:
    """The compiled ``lstm_fused.cpp``, or None where it cannot be built (no compiler: the Python path
    runs, said once in the log) or ``TRAJPOOL_FUSED_LSTM=0``.

    Built once per machine (~30 s) in a private temporary folder and moved into the cache atomically;
    later processes import the cached file directly. So no process ever waits on another's build
    lock: a run killed while building (or loading) leaves nothing that makes the next one hang."""
    if os.environ.get(FUSED_ENV, "1") == "0":
        return None
    try:
        name, path = _kernel_path()
        if path.exists():
            return _import_kernel(name, path)
        # here, not at import: cpp_extension takes ~1.5 s to import and only a first build needs it
        from torch.utils.cpp_extension import load

        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="build-", dir=path.parent) as tmp:
            module = load(name=name, sources=[str(FUSED_SOURCE)], extra_cflags=FUSED_CFLAGS,
                          extra_ldflags=["-fopenmp"], build_directory=tmp, verbose=False)
            staged = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            shutil.copyfile(Path(tmp) / f"{name}.so", staged)
            os.replace(staged, path)  # atomic: a reader sees no file or the whole file
        return module
    except Exception as exc:  # no compiler, no ninja, a failed build: the Python recurrence instead
        log.info("the fused LSTM kernel is not available (%s: %s); using the Python recurrence",
                 type(exc).__name__, str(exc).splitlines()[0] if str(exc) else "")
        return None


def _use_fused(gx: torch.Tensor) -> Any | None:
    return fused_kernel() if gx.dtype == torch.float32 and gx.device.type == "cpu" else None


def recurrence(gx: torch.Tensor, w_hh: torch.Tensor, steps: int, save: bool = False):
    """The forward recurrence: gx (T, 4H, N), or (4H, N) for a constant input, and w_hh (4H, H) →
    h (T, H, N) from a zero state. ``save`` keeps every step's gate activations, cells and tanh(cell)
    for the backward (returned after h); without it one buffer of each is reused (inference)."""
    constant = gx.dim() == 2
    hid, n = w_hh.shape[1], gx.shape[-1]
    k = steps if save else 1
    acts = gx.new_empty(k, 4 * hid, n)  # σ(i), σ(f), tanh(g), σ(o)
    cells = gx.new_empty(steps if save else 2, hid, n)
    tanh_c = gx.new_empty(k, hid, n)
    hs = gx.new_empty(steps, hid, n)
    for t in range(steps):
        a, tc = acts[t % k], tanh_c[t % k]
        c, c_prev = cells[t % len(cells)], cells[(t - 1) % len(cells)]
        g_in = gx if constant else gx[t]
        if t == 0:
            a.copy_(g_in)
        else:
            torch.addmm(g_in, w_hh, hs[t - 1], out=a)
        torch.sigmoid_(a[:2 * hid])
        torch.tanh_(a[2 * hid:3 * hid])
        torch.sigmoid_(a[3 * hid:])
        i, f, g, o = a[:hid], a[hid:2 * hid], a[2 * hid:3 * hid], a[3 * hid:]
        if t == 0:
            torch.mul(i, g, out=c)
        else:
            torch.mul(f, c_prev, out=c).addcmul_(i, g)
        torch.tanh(c, out=tc)
        torch.mul(o, tc, out=hs[t])
    return hs, acts, cells, tanh_c


class _Recurrence(torch.autograd.Function):
    """``recurrence`` with its hand-written backward."""

    @staticmethod
    @torch.amp.custom_fwd(device_type="cpu", cast_inputs=torch.float32)  # the recurrence stays float32
    def forward(ctx, gx: torch.Tensor, w_hh: torch.Tensor, steps: int) -> torch.Tensor:
        kernel = _use_fused(gx)
        out = kernel.forward(gx.contiguous(), w_hh.contiguous(), steps, True) if kernel is not None else []
        if not out:  # no kernel, or an inf/NaN input (the kernel's fast math is exact for finite inputs only)
            kernel, out = None, recurrence(gx, w_hh, steps, save=True)
        hs, acts, cells, tanh_c = out
        ctx.constant = gx.dim() == 2
        ctx.fused = kernel is not None
        ctx.save_for_backward(w_hh, acts, cells, tanh_c, hs)
        return hs

    @staticmethod
    @once_differentiable
    @torch.amp.custom_bwd(device_type="cpu")
    def backward(ctx, grad_h: torch.Tensor):  # type: ignore[override]  # one output: one gradient, not *grad_outputs
        w_hh, acts, cells, tanh_c, hs = ctx.saved_tensors
        kernel = fused_kernel() if ctx.fused else None
        if kernel is not None:
            grad_gx, grad_w = kernel.backward(grad_h, w_hh.contiguous(), acts, cells, tanh_c, hs, ctx.constant)
            return grad_gx, grad_w, None
        steps, hid, n = hs.shape
        grad_h = grad_h.contiguous()
        d_gates = acts.new_empty(steps, 4 * hid, n)
        grad_w = w_hh.new_zeros(w_hh.shape)
        w_t = w_hh.t()
        dh = grad_h[steps - 1].clone()
        dc = torch.zeros_like(dh)
        tmp = torch.empty_like(dh)
        for t in range(steps - 1, -1, -1):
            a, d = acts[t], d_gates[t]
            i, f, g, o = a[:hid], a[hid:2 * hid], a[2 * hid:3 * hid], a[3 * hid:]
            d_i, d_f, d_g, d_o = d[:hid], d[hid:2 * hid], d[2 * hid:3 * hid], d[3 * hid:]
            tc = tanh_c[t]
            # dc += dh · o · (1 − tanh²c);  d_o = dh · tanh c · o(1 − o)
            torch.mul(dh, o, out=tmp)
            dc.add_(tmp)
            torch.mul(tmp, tc, out=d_o)  # dh·o·tanh c
            dc.addcmul_(d_o, tc, value=-1.0)
            d_o.sub_(d_o * o)
            # d_i = dc · g · i(1 − i);  d_g = dc · i · (1 − g²);  d_f = dc · c_prev · f(1 − f)
            torch.mul(dc, i, out=d_g)
            torch.mul(d_g, g, out=d_i)
            d_i.sub_(d_i * i)
            d_g.addcmul_(d_g * g, g, value=-1.0)
            if t > 0:
                torch.mul(dc, cells[t - 1], out=d_f).mul_(f)
                d_f.sub_(d_f * f)
                dc.mul_(f)
                grad_w.addmm_(d, hs[t - 1].t())
                dh = torch.addmm(grad_h[t - 1], w_t, d)
            else:
                d_f.zero_()
        grad_gx = d_gates.sum(0) if ctx.constant else d_gates
        return grad_gx, grad_w, None


def _weights(lstm: nn.LSTM) -> tuple[torch.Tensor, torch.Tensor]:
    """(W_ih, W_hh) of the first layer (nn.LSTM sets its parameters by name: untyped attributes)."""
    return cast(torch.Tensor, lstm.weight_ih_l0), cast(torch.Tensor, lstm.weight_hh_l0)


def _bias(lstm: nn.LSTM) -> torch.Tensor:
    return (cast(torch.Tensor, lstm.bias_ih_l0) + cast(torch.Tensor, lstm.bias_hh_l0)).unsqueeze(1)  # (4H, 1)


def lstm_last_hidden(lstm: nn.LSTM, x_t: torch.Tensor) -> torch.Tensor:
    """``lstm`` (one layer) on x_t (T, E, N) — time-major, transposed — from a zero state → the last
    hidden state (N, H), with the hand-written backward. (Without gradients oneDNN's fused forward is
    2× faster at these sizes: use ``nn.LSTM`` there.)"""
    w_ih, w_hh = _weights(lstm)
    gx = torch.baddbmm(_bias(lstm).unsqueeze(0), w_ih.unsqueeze(0).expand(x_t.shape[0], -1, -1), x_t)  # (T, 4H, N)
    return _Recurrence.apply(gx, w_hh, x_t.shape[0])[-1].t()


def lstm_constant_input(lstm: nn.LSTM, x: torch.Tensor, steps: int) -> torch.Tensor:
    """``lstm`` run ``steps`` steps on the same input x (N, E) at every step → (N, steps, H); the
    input projection is computed once instead of at every step."""
    w_ih, w_hh = _weights(lstm)
    gx = torch.addmm(_bias(lstm), w_ih, x.t())  # (4H, N)
    return _Recurrence.apply(gx, w_hh, steps).permute(2, 0, 1)


def lstm_constant_input_inference(lstm: nn.LSTM, head: nn.Linear, x: torch.Tensor, steps: int) -> torch.Tensor:
    """Without gradients, float32 (no autocast): ``head`` applied to every hidden state of ``lstm`` run
    ``steps`` steps on the constant input x (N, E) → (N, steps, P); keeps no per-step state but h."""
    w_ih, w_hh = _weights(lstm)
    gx = torch.addmm(_bias(lstm), w_ih, x.t())  # (4H, N)
    hs = recurrence(gx, w_hh, steps)[0]  # (T, H, N)
    w = head.weight.unsqueeze(0).expand(steps, -1, -1)
    raw = torch.baddbmm(head.bias.view(1, -1, 1), w, hs)  # (T, P, N), no copy of hs
    return raw.permute(2, 0, 1)

