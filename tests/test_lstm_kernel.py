"""The fused LSTM training kernel (models/lstm_kernel.py) against nn.LSTM, its reference: the last
hidden state and every gradient, for the window sizes and widths the thesis models use."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import pytest
import torch
from torch import nn

from har_utils.models import lstm_kernel, nets
from har_utils.models.nets import LSTM1S


@pytest.fixture
def threads():
    before = torch.get_num_threads()
    yield torch.set_num_threads
    torch.set_num_threads(before)


@pytest.fixture
def fresh_load(monkeypatch):
    """lstm_kernel.load() decided again inside the test, and the process's decision restored after."""
    lstm_kernel.load.cache_clear()
    yield monkeypatch
    monkeypatch.undo()
    lstm_kernel.load.cache_clear()


def _reference(lstm: nn.LSTM, x: torch.Tensor, grad_out: torch.Tensor):
    """nn.LSTM's h_last and the gradients of <h_last, grad_out> w.r.t. x and the four parameters."""
    x = x.clone().requires_grad_()
    _, (h, _) = lstm(x)
    params = [lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0]
    grads = torch.autograd.grad((h[-1] * grad_out).sum(), [x, *params])
    return h[-1].detach(), grads


def _fused(lstm: nn.LSTM, x: torch.Tensor, grad_out: torch.Tensor, input_grad: bool = True):
    x = x.clone().requires_grad_(input_grad)
    assert lstm_kernel._fusable(lstm, x)
    h = lstm_kernel.last_hidden(lstm, x)
    params = [lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0]
    grads = torch.autograd.grad((h * grad_out).sum(), [x, *params] if input_grad else params)
    return h.detach(), grads


@pytest.fixture(scope="module")
def kernel():
    if lstm_kernel.load() is not None:
        if shutil.which("g++") and shutil.which("gcc"):
            pytest.fail(f"a compiler is here but the fused LSTM kernel did not build: {lstm_kernel.load()}")
        pytest.skip(f"no fused LSTM kernel on this machine: {lstm_kernel.load()}")
    return True


def test_the_kernel_builds_where_a_compiler_is():
    """CI has g++: the training there must run the kernel, not silently nn.LSTM."""
    if not shutil.which("g++"):
        pytest.skip("no g++ on this machine")
    assert lstm_kernel.load() is None


@pytest.mark.parametrize("n_threads", [1, 2])
@pytest.mark.parametrize("window", [1, 2, 3, 15])
@pytest.mark.parametrize("batch,features,hidden", [(1, 5, 5), (7, 23, 11), (300, 59, 59)])
def test_last_hidden_and_gradients_equal_nn_lstm(kernel, threads, n_threads, window, batch, features, hidden):
    threads(n_threads)
    torch.manual_seed(window * 1000 + batch)
    lstm = nn.LSTM(features, hidden, batch_first=True)
    x = torch.randn(batch, window, features) * 2  # gates well into saturation for some units
    grad_out = torch.randn(batch, hidden)
    h_ref, g_ref = _reference(lstm, x, grad_out)
    h, g = _fused(lstm, x, grad_out)
    torch.testing.assert_close(h, h_ref, rtol=1e-5, atol=1e-6)
    for name, a, b in zip(["x", "weight_ih", "weight_hh", "bias_ih", "bias_hh"], g, g_ref):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=2e-5, msg=lambda m, name=name: f"d{name}: {m}")


def test_a_time_major_view_and_a_feature_slice_as_the_nets_pass_them(kernel):
    """LSTM1S gets (B, w, F) transposed views of time-major batches, LSTM3S column slices of them."""
    torch.manual_seed(1)
    lstm = nn.LSTM(7, 7, batch_first=True)
    time_major = torch.randn(3, 64, 20)
    x = time_major.transpose(0, 1)[..., 4:11]
    grad_out = torch.randn(64, 7)
    h_ref, g_ref = _reference(lstm, x, grad_out)
    h, g = _fused(lstm, x, grad_out)
    torch.testing.assert_close(h, h_ref, rtol=1e-5, atol=1e-6)
    for a, b in zip(g, g_ref):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=2e-5)


def test_without_an_input_gradient_the_parameter_gradients_are_the_same(kernel):
    torch.manual_seed(2)
    lstm = nn.LSTM(12, 12, batch_first=True)
    x, grad_out = torch.randn(40, 3, 12), torch.randn(40, 12)
    _, g_ref = _reference(lstm, x, grad_out)
    _, g = _fused(lstm, x, grad_out, input_grad=False)
    for a, b in zip(g, g_ref[1:]):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=2e-5)


def test_nan_stays_in_its_window(kernel):
    """-ffast-math must not change how NaN flows: a NaN input spoils its own window's state only."""
    torch.manual_seed(3)
    lstm = nn.LSTM(6, 6, batch_first=True)
    x = torch.randn(10, 3, 6)
    x[4, 1, 2] = float("nan")
    h = lstm_kernel.last_hidden(lstm, x.requires_grad_())
    _, (h_ref, _) = lstm(x)
    assert torch.equal(torch.isnan(h), torch.isnan(h_ref[-1]))
    assert torch.isnan(h[4]).all() and not torch.isnan(h[torch.arange(10) != 4]).any()


def test_loading_the_kernel_keeps_denormals(kernel):
    """Linking with -ffast-math would set flush-to-zero for the whole process; we only compile with it."""
    tiny = torch.tensor([1e-39]) * torch.tensor([1.0])
    assert tiny.item() != 0.0


@pytest.mark.parametrize("dropout", [0.0, 0.3])
def test_training_uses_the_kernel_and_follows_nn_lstm(kernel, fresh_load, dropout):
    """Five Adam steps of an LSTM1S as the trainer takes them (loss_and_grads), with the kernel and with
    nn.LSTM from the same start and seed: the same dropout masks, so the same weights up to rounding."""
    x = torch.randn(256, 3, 20)
    y = torch.randint(0, 4, (256,))

    def train(env: str) -> tuple[list[torch.Tensor], list[int]]:
        fresh_load.setenv(lstm_kernel.ENV_SWITCH, env)
        lstm_kernel.load.cache_clear()
        torch.manual_seed(0)
        net = LSTM1S(20, 4, dropout=dropout).train()
        opt = torch.optim.Adam(net.parameters(), lr=1e-2)
        hits = []
        for _ in range(5):
            opt.zero_grad()
            loss, right = nets.loss_and_grads(net, x, y)
            assert not loss.requires_grad
            opt.step()
            hits.append(int(right))
        return [p.detach().clone() for p in net.parameters()], hits

    (fused, fused_hits), (plain, plain_hits) = train("1"), train("0")
    assert lstm_kernel.load() == f"{lstm_kernel.ENV_SWITCH}=0"
    for a, b in zip(fused, plain):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    assert fused_hits == plain_hits


def _modules_loss(net: LSTM1S, x: torch.Tensor, y: torch.Tensor):
    """The reference: nn.LSTM, the net's own dropout module and head, nn.CrossEntropyLoss, autograd."""
    _, (h, _) = net.lstm(x)
    logits = net.head(net.dropout(h[-1]))
    return nn.CrossEntropyLoss()(logits, y), (logits.argmax(dim=1) == y).sum()


@pytest.mark.parametrize("n_threads", [1, 2])
@pytest.mark.parametrize(
    "window,batch,features,classes", [(1, 1, 5, 2), (3, 7, 23, 3), (3, 512, 59, 8), (15, 300, 59, 8)]
)
@pytest.mark.parametrize("dropout", [0.0, 0.15])
def test_the_fused_head_loss_equals_the_modules(kernel, threads, n_threads, window, batch, features, classes, dropout):
    """lstm_kernel.head_loss: loss, hits and all six parameter gradients as the modules and autograd give
    them, with the same dropout masks for the same seed (one rand_like after the LSTM, as MaskDropout)."""
    threads(n_threads)
    torch.manual_seed(batch + window)
    net = LSTM1S(features, classes, dropout=dropout).train()
    x, y = torch.randn(batch, window, features) * 2, torch.randint(0, classes, (batch,))
    params = list(net.parameters())
    torch.manual_seed(1)
    ref_loss, ref_hits = _modules_loss(net, x, y)
    ref_grads = torch.autograd.grad(ref_loss, params)
    torch.manual_seed(1)
    loss, hits, grads = lstm_kernel.head_loss(net.lstm, net.dropout.p, net.head, x, y)
    torch.testing.assert_close(loss, ref_loss.detach(), rtol=1e-5, atol=1e-6)
    assert int(hits) == int(ref_hits)
    assert [p for p, _ in grads] == params and not loss.requires_grad
    for (_, g), r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6)
    # loss_and_grads adds them to .grad as loss.backward() does: twice = double
    torch.manual_seed(1)
    nets.loss_and_grads(net, x, y)
    torch.manual_seed(1)
    nets.loss_and_grads(net, x, y)
    for p, r in zip(params, ref_grads):
        torch.testing.assert_close(p.grad, 2 * r, rtol=1e-4, atol=1e-6)
    assert net.lstm.bias_ih_l0.grad is not net.lstm.bias_hh_l0.grad


def test_a_label_outside_the_classes_is_an_error_naming_the_window(kernel):
    net = LSTM1S(5, 3).train()
    y = torch.tensor([0, 2, 3, 1])
    with pytest.raises(RuntimeError, match=r"label 3 of window 2 is not a class in \[0, 3\)"):
        lstm_kernel.head_loss(net.lstm, 0.0, net.head, torch.randn(4, 3, 5), y)


def test_outside_training_the_loss_comes_from_the_modules(fresh_load):
    """Evaluation, no grad, float64 or the switch off: head_loss declines and loss_and_grads runs forward()
    and autograd."""
    torch.manual_seed(2)
    net = LSTM1S(6, 3, dropout=0.2)
    x, y = torch.randn(9, 4, 6), torch.randint(0, 3, (9,))
    assert lstm_kernel.head_loss(net.lstm, 0.2, net.head, x, y.int()) is None  # labels not int64
    net.eval()
    assert lstm_kernel.head_loss(net.lstm, 0.2, net.head, x, y) is None
    loss, hits = nets.loss_and_grads(net, x, y)
    logits = net(x)
    expected = nn.functional.cross_entropy(logits, y)
    assert torch.equal(loss, expected.detach())
    assert int(hits) == int((logits.argmax(1) == y).sum())
    for p, g in zip(net.parameters(), torch.autograd.grad(expected, list(net.parameters()))):
        torch.testing.assert_close(p.grad, g)
    net.train()
    with torch.no_grad():
        assert lstm_kernel.head_loss(net.lstm, 0.2, net.head, x, y) is None
    fresh_load.setenv(lstm_kernel.ENV_SWITCH, "0")
    lstm_kernel.load.cache_clear()
    assert lstm_kernel.head_loss(net.lstm, 0.2, net.head, x, y) is None


def test_inference_float64_and_the_switch_use_nn_lstm(fresh_load):
    torch.manual_seed(4)
    lstm = nn.LSTM(5, 5, batch_first=True)
    x = torch.randn(8, 3, 5)
    with torch.no_grad():
        _, (h_ref, _) = lstm(x)
        assert torch.equal(lstm_kernel.last_hidden(lstm, x), h_ref[-1])
    assert not lstm_kernel._fusable(lstm.eval(), x)
    assert not lstm_kernel._fusable(lstm.train().double(), x.double())
    fresh_load.setenv(lstm_kernel.ENV_SWITCH, "0")
    lstm_kernel.load.cache_clear()
    assert not lstm_kernel._fusable(lstm.float(), x)


def test_a_failed_build_warns_once_and_training_falls_back(fresh_load, caplog):
    from torch.utils import cpp_extension

    def broken(*args, **kwargs):
        raise RuntimeError("Error building extension 'har_lstm': g++: not found")

    fresh_load.delenv(lstm_kernel.ENV_SWITCH, raising=False)
    fresh_load.setattr(cpp_extension, "load", broken)
    lstm_kernel.load.cache_clear()
    with caplog.at_level(logging.WARNING, logger=lstm_kernel.__name__):
        net = LSTM1S(6, 3).train()
        out = net(torch.randn(4, 3, 6))
        out.sum().backward()
        net(torch.randn(4, 3, 6))
    warnings = [r for r in caplog.records if "fused LSTM training kernel is unavailable" in r.getMessage()]
    assert len(warnings) == 1 and "g++: not found" in warnings[0].getMessage()
    assert net.lstm.weight_hh_l0.grad is not None


def test_a_build_killed_halfway_does_not_hang_later_ones(fresh_load, tmp_path):
    """torch's builder waits while its lock file exists; one left by a killed build is removed first."""
    from torch.utils import cpp_extension

    fresh_load.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path))
    build_dir = Path(cpp_extension._get_build_directory("har_lstm_test", verbose=False))
    build_dir.mkdir(parents=True, exist_ok=True)  # torch makes it already
    (build_dir / "lock").write_text("")  # what a build killed by Ctrl-C leaves
    (build_dir / "notes.txt").write_text("not ours")
    seen = {}

    def fake_load(name, sources, build_directory, **kwargs):
        seen.update(name=name, lock_left=(Path(build_directory) / "lock").exists(), build_directory=build_directory)

    fresh_load.setattr(cpp_extension, "load", fake_load)
    lstm_kernel._build_and_load("har_lstm_test")
    assert seen == {"name": "har_lstm_test", "lock_left": False, "build_directory": str(build_dir)}
    assert (build_dir / "notes.txt").read_text() == "not ours"


def test_a_failed_compile_is_reported_by_the_compilers_own_error_line(fresh_load):
    from torch.utils import cpp_extension

    def broken(*args, **kwargs):  # what torch raises when ninja's compile step fails
        raise RuntimeError(
            "Error building extension 'har_lstm_x': [1/2] c++ -MMD -c lstm_kernel.cpp\n"
            "FAILED: lstm_kernel.o\nlstm_kernel.cpp:140:27: error: cannot bind non-const lvalue\n"
            "ninja: build stopped: subcommand failed."
        )

    fresh_load.delenv(lstm_kernel.ENV_SWITCH, raising=False)
    fresh_load.setattr(cpp_extension, "load", broken)
    lstm_kernel.load.cache_clear()
    assert lstm_kernel.load() == "RuntimeError: lstm_kernel.cpp:140:27: error: cannot bind non-const lvalue"


def test_a_misspelt_switch_is_an_error_naming_it(fresh_load):
    fresh_load.setenv(lstm_kernel.ENV_SWITCH, "of")
    lstm_kernel.load.cache_clear()
    with pytest.raises(ValueError, match="HAR_LSTM_KERNEL='of' is not a yes/no value"):
        lstm_kernel.load()


def _stream_groups(widths):
    pos, groups = 0, {}
    for k, w in enumerate(widths):
        groups[f"g{k}"] = slice(pos, pos + w)
        pos += w
    return groups, pos


@pytest.mark.parametrize("n_threads", [1, 2])
@pytest.mark.parametrize(
    "widths,window,batch,classes", [((36, 18, 5), 3, 512, 8), ((4, 3), 1, 7, 3), ((36, 18, 5), 15, 300, 8)]
)
@pytest.mark.parametrize("dropout", [0.0, 0.15])
def test_the_fused_streams_loss_equals_the_3s_lstms_modules(
    kernel, threads, n_threads, widths, window, batch, classes, dropout
):
    """lstm_kernel.streams_loss (LSTM3S.fused_loss): loss, hits and every parameter's gradient as the
    LSTM3S modules (through nn.LSTM) and autograd give them, with the same dropout masks for a seed."""
    from har_utils.models.nets import LSTM3S

    threads(n_threads)
    groups, F = _stream_groups(widths)
    torch.manual_seed(batch + window)
    net = LSTM3S(groups, classes, dropout=dropout).train()
    x, y = torch.randn(batch, window, F) * 2, torch.randint(0, classes, (batch,))
    params = list(net.parameters())

    def modules():
        summed = 0
        for stream, (a, b) in zip(net.streams, net.slices):
            _, (h, _) = stream.lstm(x[..., a:b])
            summed = summed + torch.softmax(stream.head(stream.dropout(h[-1])), dim=-1)
        logits = net.head(summed)
        return nn.CrossEntropyLoss()(logits, y), (logits.argmax(dim=1) == y).sum()

    torch.manual_seed(1)
    ref_loss, ref_hits = modules()
    ref_grads = torch.autograd.grad(ref_loss, params)
    torch.manual_seed(1)
    fused = lstm_kernel.streams_loss(net.streams, net.head, [x[..., a:b] for a, b in net.slices], y)
    assert fused is not None
    loss, hits, grads = fused
    torch.testing.assert_close(loss, ref_loss.detach(), rtol=1e-5, atol=1e-6)
    assert int(hits) == int(ref_hits)
    assert [p for p, _ in grads] == params
    for (_, g), r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6)
    torch.manual_seed(1)
    loss, _ = nets.loss_and_grads(net, x, y)
    for p, r in zip(params, ref_grads):
        torch.testing.assert_close(p.grad, r, rtol=1e-4, atol=1e-6)


def test_the_3s_lstm_outside_training_and_with_mixed_dropout_uses_the_modules(kernel):
    from har_utils.models.nets import LSTM3S

    groups, F = _stream_groups((4, 3))
    net = LSTM3S(groups, 3, dropout=0.2).train()
    x, y = torch.randn(6, 3, F), torch.randint(0, 3, (6,))
    xs = [x[..., a:b] for a, b in net.slices]
    net.streams[1].dropout.p = 0.3  # one p per call: the modules' path
    assert lstm_kernel.streams_loss(net.streams, net.head, xs, y) is None
    net.streams[1].dropout.p = 0.2
    assert lstm_kernel.streams_loss(net.streams, net.head, xs, y) is not None
    net.eval()
    assert lstm_kernel.streams_loss(net.streams, net.head, xs, y) is None
    loss, hits = nets.loss_and_grads(net, x, y)
    logits = net(x)
    assert torch.equal(loss, nn.functional.cross_entropy(logits, y).detach())
    assert int(hits) == int((logits.argmax(1) == y).sum())


# ----------------------------------------------------------------------------- saturated gates (issue 25)


def _real_windows(window: int = 12, batch: int = 96) -> torch.Tensor:
    """Standardised windows (B, w, 100) of one real Reach-to-Grasp recording: x, y of its 50 OpenPose
    joints in pixels, 0 where a joint was not found, standardised with the recording's own mean and std
    as training standardises (a joint found in few frames then reads as a large value)."""
    import gzip

    import numpy as np

    from har_utils.models.nets import fit_standardisation, standardise
    from shared_data import REACH_TO_GRASP

    path = REACH_TO_GRASP / "P1" / "P1_L_01.csv.gz"
    if not path.is_file():
        pytest.skip(f"real data not available at {path}")
    with gzip.open(path, "rt") as f:
        header = f.readline().strip().split(",")
        rows = np.loadtxt(f, delimiter=",", dtype=np.float32)
    xy = [i for i, h in enumerate(header) if h.endswith((".x", ".y"))]
    frames = rows[:, xy]
    z = standardise(frames, *fit_standardisation(frames))
    starts = np.linspace(0, len(z) - window, batch).astype(int)
    return torch.from_numpy(np.stack([z[s : s + window] for s in starts]))


def _saturating_lstm1s(n_features: int, n_classes: int, gain: float) -> LSTM1S:
    """An LSTM1S whose input weights are `gain` times Keras' initial ones: gate pre-activations far
    beyond the float32 range of exp (|a| > 88), where trained weights took them on real data."""
    torch.manual_seed(3)
    net = LSTM1S(n_features, n_classes, dropout=0.0).train()
    with torch.no_grad():
        net.lstm.weight_ih_l0.mul_(gain)
    return net


def test_saturated_gates_on_real_skeletons_give_nn_lstms_values_not_nan(kernel):
    """The regression of issue 25: the 1S-LSTM trained through the kernel on the real Reach-to-Grasp
    skeletons turned NaN in its 30th epoch. Cause: the sigmoid 1 / (1 + exp(-a)), which -ffast-math
    vectorises as a reciprocal estimate plus a Newton step, is 0 * (2 - inf * 0) = NaN once exp(-a)
    overflows (a < -88; c < -44 in tanh). nn.LSTM gives 0 there. The kernel now never divides by
    an infinite value; its h_last, loss and every gradient equal nn.LSTM + autograd's."""
    x = _real_windows()
    net = _saturating_lstm1s(x.shape[2], 5, gain=60.0)
    pre = x.reshape(-1, x.shape[2]) @ net.lstm.weight_ih_l0.detach().t()
    assert float(pre.min()) < -100 and float(pre.max()) > 100  # the test reaches the overflow
    grad_out = torch.randn(x.shape[0], x.shape[2], generator=torch.Generator().manual_seed(1))
    h_ref, g_ref = _reference(net.lstm, x, grad_out)
    h, g = _fused(net.lstm, x, grad_out)
    assert torch.isfinite(h).all() and all(torch.isfinite(t).all() for t in g)
    torch.testing.assert_close(h, h_ref, rtol=1e-4, atol=1e-5)
    for got, want in zip(g, g_ref):
        torch.testing.assert_close(got, want, rtol=1e-3, atol=1e-4)
    # the fused step the trainer takes (dropout off: the same function either way)
    y = torch.arange(x.shape[0]) % 5
    loss, hits, grads = lstm_kernel.head_loss(net.lstm, 0.0, net.head, x, y)
    net.zero_grad()
    logits = net(x)
    ref = nn.functional.cross_entropy(logits, y)
    ref.backward()
    assert torch.isfinite(loss) and int(hits) == int((logits.argmax(1) == y).sum())
    torch.testing.assert_close(loss, ref.detach(), rtol=1e-4, atol=1e-5)
    for p, got in grads:
        torch.testing.assert_close(got, p.grad, rtol=1e-3, atol=1e-4)


def test_saturated_gates_in_the_3s_lstm_streams_give_the_modules_values(kernel):
    """The same fault cannot hide in the 3S-LSTM's fused streams (nor the TS-LSTM's members, which are
    LSTM1S nets): the streams share the cell, and their loss and gradients equal the modules'."""
    x = _real_windows(window=7, batch=64)
    net = nets.LSTM3S({"body": slice(0, 16), "hands": slice(16, 100)}, 5, dropout=0.0).train()
    with torch.no_grad():
        for stream in net.streams:
            stream.lstm.weight_ih_l0.mul_(60.0)
    y = torch.arange(x.shape[0]) % 5
    loss, hits, grads = net.fused_loss(x, y)
    net.zero_grad()
    ref = nn.functional.cross_entropy(net(x), y)
    ref.backward()
    assert torch.isfinite(loss)
    torch.testing.assert_close(loss, ref.detach(), rtol=1e-4, atol=1e-5)
    for p, got in grads:
        assert torch.isfinite(got).all()
        torch.testing.assert_close(got, p.grad, rtol=1e-3, atol=1e-4)
