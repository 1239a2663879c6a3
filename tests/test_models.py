"""The four nets and the per-frame predictor: shapes, probabilities, alignment, NaN handling."""

import numpy as np
import pytest
import torch

from har_utils.core.windows import end_aligned_windows
from har_utils.models.nets import (
    FNN,
    LSTM1S,
    LSTM3S,
    FramewisePredictor,
    MaskDropout,
    check_groups,
    fit_standardisation,
    standardise,
    ts_lstm_members,
    windowed_logits,
)

F, C = 9, 4
GROUPS = {"pose2d": slice(0, 5), "depth": slice(5, 8), "obj": slice(8, 9)}


def raw(T: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    X = (rng.normal(size=(T, F)) * 50 + 300).astype(np.float32)
    X[rng.random((T, F)) < 0.1] = np.nan  # missed joints / invalid depth
    return X


def predictor(kind: str, windows=(3,), seed: int = 0) -> FramewisePredictor:
    torch.manual_seed(seed)
    X = raw(200, seed=99)
    mean, std = fit_standardisation(X)
    if kind == "fnn":
        nets, ws = [FNN(F, C)], [None]
    elif kind == "lstm1s":
        nets, ws = [LSTM1S(F, C, 0.2)], list(windows)
    elif kind == "lstm3s":
        nets, ws = [LSTM3S(GROUPS, C, 0.2)], list(windows)
    else:
        nets, ws = ts_lstm_members(F, C, 0.2, windows), list(windows)
    return FramewisePredictor(nets, ws, mean, std).eval()


def test_net_output_shapes():
    x = torch.randn(6, 5, F)
    assert FNN(F, C)(x[:, 0]).shape == (6, C)
    assert LSTM1S(F, C, 0.1)(x).shape == (6, C)
    assert LSTM3S(GROUPS, C, 0.1)(x).shape == (6, C)
    assert FNN(1, 2)(torch.randn(3, 1)).shape == (3, 2)  # F // 2 = 0 would be an empty layer


def test_architectures_follow_the_thesis():
    fnn = FNN(59, 8)
    sizes = [(m.in_features, m.out_features) for m in fnn.modules() if isinstance(m, torch.nn.Linear)]
    assert sizes == [(59, 59), (59, 29), (29, 8)]
    lstm = LSTM1S(59, 8, 0.15)
    assert (lstm.lstm.input_size, lstm.lstm.hidden_size, lstm.head.out_features) == (59, 59, 8)
    assert lstm.dropout.p == 0.15
    # Keras initialisation: forget-gate bias 1, other biases 0, orthogonal recurrent kernel.
    H = 59
    np.testing.assert_array_equal(lstm.lstm.bias_ih_l0[H : 2 * H].detach(), np.ones(H))
    assert float(lstm.lstm.bias_ih_l0[:H].detach().abs().sum() + lstm.lstm.bias_hh_l0.detach().abs().sum()) == 0
    W = lstm.lstm.weight_hh_l0.detach()  # (4H, H): orthonormal columns
    np.testing.assert_allclose(W.T @ W, np.eye(H), atol=1e-5)
    three = LSTM3S({"pose2d": slice(0, 36), "depth": slice(36, 54), "obj": slice(54, 59)}, 8, 0.15)
    assert [s.lstm.hidden_size for s in three.streams] == [36, 18, 5]
    assert (three.head.in_features, three.head.out_features) == (8, 8)


def test_3s_lstm_adds_stream_probabilities():
    torch.manual_seed(0)
    net = LSTM3S(GROUPS, C, 0.0).eval()
    x = torch.randn(4, 3, F)
    summed = sum(torch.softmax(s(x[..., sl]), -1) for s, sl in zip(net.streams, GROUPS.values()))
    torch.testing.assert_close(net(x), net.head(summed))


def test_3s_lstm_needs_two_groups():
    with pytest.raises(ValueError, match=r"at least two feature groups.*\['pose2d'\]"):
        LSTM3S({"pose2d": slice(0, 36)}, C)
    assert len(LSTM3S({"pose2d": slice(0, 36), "obj": slice(36, 40)}, C).streams) == 2


def test_groups_must_tile_the_feature_axis():
    assert check_groups(GROUPS, F) == F
    with pytest.raises(ValueError, match="'depth'"):
        check_groups({"pose2d": slice(0, 5), "depth": slice(6, 8)})
    with pytest.raises(ValueError, match="cover 9 columns, the data has 10"):
        check_groups(GROUPS, 10)


@pytest.mark.parametrize(
    "kind,windows",
    [
        ("fnn", (None,)),
        ("lstm1s", (3,)),
        ("lstm1s", (12,)),
        ("lstm3s", (7,)),
        ("tslstm", (3, 7, 12, 15)),
        ("tslstm", (7, 12, 20, 25)),
    ],
)
def test_one_probability_row_per_frame_even_for_windows_longer_than_the_recording(kind, windows):
    p = predictor(kind, windows)
    X = raw(5)  # shorter than most windows
    out = p(torch.from_numpy(X))
    assert out.shape == (5, C)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out.sum(dim=1), torch.ones(5))
    np.testing.assert_allclose(p.predict_proba(X), out.detach().numpy(), rtol=1e-5, atol=1e-6)


def test_predictor_matches_net_on_numpy_windows():
    p = predictor("lstm1s", (6,))
    X = raw(40)
    Z = standardise(X, p.mean.numpy(), p.std.numpy())
    V = torch.from_numpy(np.array(end_aligned_windows(Z, 6)))
    with torch.no_grad():
        expected = torch.softmax(p.nets[0](V), -1)
        torch.testing.assert_close(p(torch.from_numpy(X)), expected)


def test_prediction_is_causal_and_limited_to_its_window():
    p = predictor("lstm1s", (5,))
    X = raw(30)
    base = p.predict_proba(X)
    future = X.copy()
    future[20:] += 500  # frames after t=19 must not matter for t <= 19
    np.testing.assert_array_equal(p.predict_proba(future)[:20], base[:20])
    past = X.copy()
    past[:10] -= 500  # window of frame t >= 14 starts at t-4 >= 10
    np.testing.assert_array_equal(p.predict_proba(past)[14:], base[14:])
    assert not np.allclose(p.predict_proba(past)[13], base[13])


def test_ts_lstm_averages_member_probabilities():
    p = predictor("tslstm", (3, 7))
    X = torch.from_numpy(raw(25))
    with torch.no_grad():
        members = [torch.softmax(logits, -1) for logits in p.member_logits(X)]
        torch.testing.assert_close(p(X), (members[0] + members[1]) / 2)
    assert p.receptive_field == 7


def test_chunked_prediction_equals_whole_recording():
    p = predictor("tslstm", (3, 12))
    X = raw(103)
    np.testing.assert_allclose(p.predict_proba(X, chunk=10), p.predict_proba(X, chunk=4096), rtol=1e-5, atol=1e-6)


def test_nan_reads_as_training_mean():
    p = predictor("lstm3s", (4,))
    X = raw(20)
    filled = np.where(np.isnan(X), p.mean.numpy(), X)
    assert np.isnan(X).any()
    np.testing.assert_allclose(p.predict_proba(X), p.predict_proba(filled), rtol=1e-5, atol=1e-6)


def test_standardisation_is_nan_aware():
    X = np.array([[1.0, np.nan, 5.0, np.nan], [3.0, 2.0, 5.0, np.nan], [np.nan, 4.0, 5.0, np.nan]])
    mean, std = fit_standardisation(X)
    np.testing.assert_allclose(mean, [2.0, 3.0, 5.0, 0.0])
    np.testing.assert_allclose(std, [1.0, 1.0, 1.0, 1.0])  # constant and all-NaN columns -> std 1
    Z = standardise(X, mean, std)
    assert not np.isnan(Z).any() and Z[0, 1] == 0.0


def test_predictor_rejects_wrong_input():
    p = predictor("fnn")
    with pytest.raises(ValueError, match=r"\(frames, 9\).*\(5, 8\)"):
        p(torch.zeros(5, 8))
    with pytest.raises(ValueError, match="one window size per net"):
        FramewisePredictor([FNN(F, C)], [None, 3], np.zeros(F), np.ones(F))


def test_windowed_logits_unfold_is_end_aligned():
    net = torch.nn.Flatten()  # identity-like: exposes the window itself
    z = torch.arange(4.0)[:, None]
    out = windowed_logits(net, z, 3)
    torch.testing.assert_close(out, torch.tensor([[0.0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3]]))


@pytest.mark.parametrize("window,align", [(1, "end"), (5, "end"), (5, "center")])
def test_windowed_logits_hands_the_net_the_windows_time_major(window, align):
    from har_utils.core.windows import end_aligned_windows, lookahead

    seen = []

    class Probe(torch.nn.Module):
        def forward(self, x):
            seen.append(x)
            return x.flatten(1)

    z = torch.randn(10, 3)
    windowed_logits(Probe(), z, window, lookahead=lookahead(window, align))
    assert torch.equal(seen[0], torch.from_numpy(np.array(end_aligned_windows(z.numpy(), window, align))))
    assert seen[0].transpose(0, 1).is_contiguous()


def test_mask_dropout_is_inverted_dropout_drawn_from_the_seed():
    d = MaskDropout(0.25)
    x = torch.ones(4000, 50, requires_grad=True)
    torch.manual_seed(0)
    a = d(x)
    torch.manual_seed(0)
    assert torch.equal(d(x), a)
    kept = a != 0
    assert abs(kept.float().mean().item() - 0.75) < 0.01
    torch.testing.assert_close(a[kept], torch.full_like(a[kept], 1 / 0.75))
    a.sum().backward()
    torch.testing.assert_close(x.grad, a.detach())  # the gradient goes through the kept units only
    assert d.eval()(x) is x and MaskDropout(0.0)(x) is x


def test_predictor_survives_save_and_load(tmp_path):
    p = predictor("tslstm", (3, 7))
    X = raw(30)
    torch.save(p, tmp_path / "model.pt")
    loaded = torch.load(tmp_path / "model.pt", weights_only=False)
    np.testing.assert_array_equal(loaded.predict_proba(X), p.predict_proba(X))
    assert loaded.windows == (3, 7)


@pytest.mark.filterwarnings("ignore:The tensor attributes")  # torch's own LSTM internals during export
def test_predictor_exports_with_a_dynamic_number_of_frames():
    # MLflow's default "pt2" format logs the model through torch.export; one export must serve any length.
    p = predictor("tslstm", (3, 7))
    frames = torch.export.Dim("frames", min=1)
    exported = torch.export.export(p, (torch.from_numpy(raw(20)),), dynamic_shapes=({0: frames},)).module()
    for T in (1, 5, 60):
        X = raw(T, seed=T)
        np.testing.assert_allclose(
            exported(torch.from_numpy(X)).detach().numpy(), p.predict_proba(X), rtol=1e-5, atol=1e-6
        )


def test_predict_proba_accepts_read_only_arrays(recwarn):
    p = predictor("lstm1s", (3,))
    X = raw(12)
    X.setflags(write=False)  # like a pandas-backed feature matrix
    assert p.predict_proba(X).shape == (12, C)
    assert not [w for w in recwarn if "not writable" in str(w.message)]
