"""A fused training kernel for the LSTM streams' `nn.LSTM` -> last hidden state.

The thesis's LSTMs (1S, 3S, TS) feed only the last step's hidden state of a one-layer LSTM to a
Dense layer. `last_hidden(lstm, x)` returns exactly that. In training (grad enabled, float32 on
the CPU) it runs the C++ kernel `lstm_kernel.cpp`: the same equations as nn.LSTM, but it skips
work these nets never need (the zero initial state's recurrent product, the input gradient,
the gradients of every step's outputs) and it splits the batch over torch's threads once per
call instead of once per tiny operation. Measured on the ECH-sized benchmark
(benchmarks/bench_models.py, `HAR_LSTM_KERNEL=0` for nn.LSTM in the same run): the 1S-LSTM's
and 3S-LSTM's epochs take a quarter to a third less time; long windows (TS-LSTM's 12 and 15)
are bound by their matrix products and gain little. Everywhere else (inference, validation,
streaming, float64, no compiler) it is nn.LSTM itself.

`head_loss(lstm, p, head, x, y)` goes one step further for the 1S-LSTM (and the TS-LSTM's
members), `streams_loss` for the 3S-LSTM: dropout, the Dense heads (and the 3S-LSTM's sum of
stream probabilities) and the cross-entropy run in the same kernel call, which returns
the loss with all its gradients (tests/test_lstm_kernel.py checks them against autograd's), so
training skips autograd for these nets (`nets.LSTM1S.fused_loss`, the trainer's hook).

The kernel is compiled on first use with torch's own extension builder
(`torch.utils.cpp_extension.load`, about 20 s, needs g++ and ninja, both on the machines we run
on) into torch's extension cache (~/.cache/torch_extensions, or $TORCH_EXTENSIONS_DIR). It is
built for the CPU it runs on (-march=native); the build's name carries a digest of that CPU and of
the kernel's source, so machines that share a home directory never load each other's build, and
two checkouts of different versions never rebuild over each other. The first build is announced
(and timed) at the default log level. If it cannot be built or
loaded, training warns once, says why, and uses nn.LSTM: same results up to float rounding,
slower. Set HAR_LSTM_KERNEL=0 to use nn.LSTM always (the benchmark's before/after).

Tested against nn.LSTM's own forward and autograd gradients (tests/test_lstm_kernel.py).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import platform
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from ..core.scheme_strings import BOOL

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("lstm_kernel.cpp")
# -ffast-math lets gcc vectorise expf (glibc's libmvec); compile flags only, see the source's header
CFLAGS = ["-O3", "-march=native", "-ffast-math", "-fopenmp"]
ENV_SWITCH = "HAR_LSTM_KERNEL"


def _cpu_digest() -> str:
    """What -march=native depends on: the machine, the CPU model and its instruction-set flags."""
    parts = [platform.machine()]
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.split(":")[0].strip() in ("model name", "flags", "Features", "CPU part"):
                parts.append(line)
                if len(parts) >= 3:
                    break
    except OSError:
        parts.append(platform.processor())
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:12]


def _ninja_on_path() -> None:
    """torch's builder runs `ninja` from PATH; the pip package's binary is in the venv's bin,
    which is not on PATH when the venv's python is called without activating it."""
    try:
        import ninja
    except ImportError:
        return
    bin_dir = getattr(ninja, "BIN_DIR", None)
    if bin_dir and bin_dir not in os.environ.get("PATH", "").split(os.pathsep):
        os.environ["PATH"] = bin_dir + os.pathsep + os.environ.get("PATH", "")


def _source_digest() -> str:
    """The kernel's source and flags: a checkout with another version of lstm_kernel.cpp gets a build of
    its own beside this one's, instead of the two rebuilding over each other in torch's cache."""
    return hashlib.sha256(SOURCE.read_bytes() + " ".join(CFLAGS).encode()).hexdigest()[:8]


def _build_and_load(name: str) -> None:
    """torch's builder, with a lock the OS releases when its holder dies.

    torch's own lock is a file that only a finished build removes: a build killed halfway (Ctrl-C
    in the first training) would leave every later process waiting on it forever. Every build of
    ours goes through the flock below, so a torch lock found while holding it is such a leftover."""
    import fcntl  # here, not at import: the package must import where fcntl does not exist (not Linux)

    from torch.utils import cpp_extension

    _ninja_on_path()
    build_dir = Path(cpp_extension._get_build_directory(name, verbose=False))
    build_dir.mkdir(parents=True, exist_ok=True)
    with open(build_dir.with_name(build_dir.name + ".har-lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        leftover = build_dir / "lock"
        if leftover.exists():
            log.warning("har_utils: removing %s, left by an LSTM kernel build that did not finish", leftover)
            leftover.unlink()
        building = not (build_dir / f"{name}.so").is_file()
        if building:  # ~20 s of silence otherwise: say it at the default log level, and how long it took
            log.warning(
                "har_utils: building the fused LSTM training kernel in %s (once per machine and "
                "kernel version, about 20 s)",
                build_dir,
            )
        t0 = time.perf_counter()
        cpp_extension.load(
            name=name,
            sources=[str(SOURCE)],
            extra_cflags=CFLAGS,
            build_directory=str(build_dir),
            is_python_module=False,
            verbose=False,
        )
        if building:
            log.warning("har_utils: built the fused LSTM training kernel in %.0f s", time.perf_counter() - t0)


@functools.lru_cache(maxsize=1)
def load() -> str | None:
    """Build (once per machine) and load the kernel; None when it is usable, else why not."""
    switch = os.environ.get(ENV_SWITCH, "").strip()
    if switch:
        try:
            on = BOOL.parse(switch)
        except ValueError:
            raise ValueError(f"{ENV_SWITCH}={switch!r} is not {BOOL.expected}") from None
        if not on:
            return f"{ENV_SWITCH}=0"
    if platform.system() != "Linux":
        return f"the kernel is built for Linux only (this is {platform.system()})"
    try:
        _build_and_load(f"har_lstm_{_cpu_digest()}_{_source_digest()}")
        torch.ops.har_lstm.forward  # noqa: B018 (a look-up that raises unless the TORCH_LIBRARY block registered it)
    except Exception as exc:  # no compiler, no ninja, a failed build: nn.LSTM
        lines = str(exc).strip().splitlines() or [""]
        errors = (
            [line.strip() for line in lines if "error:" in line]  # the compiler's own message first
            or [line.strip() for line in lines if "error" in line.lower() and "subcommand failed" not in line]
        )
        reason = f"{type(exc).__name__}: {errors[0] if errors else lines[-1]}"
        log.warning(
            "har_utils: the fused LSTM training kernel is unavailable (%s); training uses "
            "nn.LSTM instead (same results up to float rounding, slower)",
            reason,
        )
        return reason
    return None


def available() -> bool:
    return load() is None


class _LastHidden(torch.autograd.Function):
    """h_last of a one-layer, zero-initialised LSTM over time-major x (w, B, F)."""

    @staticmethod
    def forward(ctx, x, w_ih, w_hh, b_ih, b_hh):
        h_last, *saved = torch.ops.har_lstm.forward(x, w_ih, w_hh, b_ih, b_hh)
        ctx.save_for_backward(x, w_ih, w_hh, *saved)
        return h_last

    @staticmethod
    def backward(ctx, dh_last):
        need_dx = ctx.needs_input_grad[0]
        dx, dw_ih, dw_hh, db = torch.ops.har_lstm.backward(dh_last, *ctx.saved_tensors, need_dx)
        return (dx if need_dx else None), dw_ih, dw_hh, db, db


def _fusable(lstm: nn.LSTM, x: torch.Tensor) -> bool:
    return (
        torch.is_grad_enabled()
        and lstm.training
        and x.dtype == torch.float32
        and x.device.type == "cpu"
        and x.dim() == 3
        and lstm.batch_first
        and lstm.num_layers == 1
        and lstm.bias
        and not lstm.bidirectional
        and lstm.proj_size == 0
        and lstm.weight_ih_l0.dtype == torch.float32
        and (x.requires_grad or lstm.weight_ih_l0.requires_grad)
        and available()
    )


def head_loss(
    lstm: nn.LSTM, dropout: float, head: nn.Linear, x: torch.Tensor, y: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, list[tuple[nn.Parameter, torch.Tensor]]] | None:
    """(mean cross-entropy, number of windows whose argmax is y, [(parameter, its gradient)]) of
    head(dropout(last_hidden(lstm, x))) against labels y, as `nn.CrossEntropyLoss`, `nets.MaskDropout`
    (the same dropout masks for the same seed) and autograd compute them, in one kernel call; None
    where the kernel does not apply (see `_fusable`; the caller then runs the modules). The 1S-LSTM's
    whole training step: around the LSTM itself it saves a dozen small operations and the autograd
    graph. The loss and the gradients carry no graph."""
    if not (_fusable(lstm, x) and _head_fusable(head) and _labels_fusable(y)):
        return None
    with torch.no_grad():
        loss, hits, *grads = torch.ops.har_lstm.head_loss(
            x.transpose(0, 1).contiguous(),
            y.contiguous(),
            lstm.weight_ih_l0,
            lstm.weight_hh_l0,
            lstm.bias_ih_l0,
            lstm.bias_hh_l0,
            head.weight,
            head.bias,
            float(dropout),
        )
    return loss, hits, _stream_grads(lstm, head, *grads)


def streams_loss(
    streams: Sequence[nn.Module], head: nn.Linear, xs: Sequence[torch.Tensor], y: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, list[tuple[nn.Parameter, torch.Tensor]]] | None:
    """`head_loss` for the 3S-LSTM: each stream (an `nets.LSTM1S`: .lstm, .dropout, .head) on its input
    xs[k] gives softmax(stream(xs[k])); their sum goes through `head` to the mean cross-entropy
    against y. (loss, hits, [(parameter, gradient)] in the modules' parameter order: the streams',
    then the head's), or None where the kernel does not apply."""
    ps = {float(s.dropout.p) for s in streams}
    if not (
        len(ps) == 1
        and len(xs) == len(streams)
        and _head_fusable(head)
        and _labels_fusable(y)
        and all(_head_fusable(s.head) and _fusable(s.lstm, x) for s, x in zip(streams, xs))
    ):
        return None
    lstm = [
        p for s in streams for p in (s.lstm.weight_ih_l0, s.lstm.weight_hh_l0, s.lstm.bias_ih_l0, s.lstm.bias_hh_l0)
    ]
    heads = [p for s in streams for p in (s.head.weight, s.head.bias)]
    with torch.no_grad():
        loss, hits, *grads = torch.ops.har_lstm.streams_loss(
            [x.transpose(0, 1).contiguous() for x in xs], y.contiguous(), lstm, heads, head.weight, head.bias, ps.pop()
        )
    pairs = [pair for k, s in enumerate(streams) for pair in _stream_grads(s.lstm, s.head, *grads[5 * k : 5 * k + 5])]
    return loss, hits, pairs + [(head.weight, grads[-2]), (head.bias, grads[-1])]


def _head_fusable(head: nn.Linear) -> bool:
    return head.bias is not None and head.weight.dtype == torch.float32


def _labels_fusable(y: torch.Tensor) -> bool:
    return y.dtype == torch.int64 and y.dim() == 1


def _stream_grads(
    lstm: nn.LSTM, head: nn.Linear, d_ih, d_hh, d_b, d_w, d_bias
) -> list[tuple[nn.Parameter, torch.Tensor]]:
    """One stream's kernel gradients paired with its parameters (in their module order); the LSTM's
    two biases share one gradient, each gets its own tensor."""
    return [
        (lstm.weight_ih_l0, d_ih),
        (lstm.weight_hh_l0, d_hh),
        (lstm.bias_ih_l0, d_b),
        (lstm.bias_hh_l0, d_b.clone()),
        (head.weight, d_w),
        (head.bias, d_bias),
    ]


def add_grads(grads: Sequence[tuple[nn.Parameter, torch.Tensor]]) -> None:
    """Add each gradient to its parameter's .grad, as loss.backward() adds them."""
    for p, g in grads:
        p.grad = g if p.grad is None else p.grad + g


def last_hidden(lstm: nn.LSTM, x: torch.Tensor) -> torch.Tensor:
    """The last step's hidden state (B, H) of `lstm` (batch_first) over x (B, w, F), zero initial state.

    The fused kernel in training, nn.LSTM otherwise (see the module docstring); the same value
    either way, up to float rounding. Dropout between LSTM layers does not arise (one layer)."""
    if _fusable(lstm, x):
        return _LastHidden.apply(
            x.transpose(0, 1).contiguous(), lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0
        )
    _, (h, _) = lstm(x)
    return h[-1]
