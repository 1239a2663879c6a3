"""MS-TCN: shapes, causality, padding masks, the smoothing loss, learning temporal context, the Classifier contract."""

import math

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from har_utils.models import registry
from har_utils.models.hparams import load_hparams, model_hparams
from har_utils.models.mstcn import (
    MSTCN,
    CausalStream,
    DilatedResidualLayer,
    SequencePredictor,
    mstcn_loss,
    pad_batch,
    smoothing_loss,
)
from har_utils.models.nets import FramewisePredictor
from har_utils.models.train import build_classifier

GROUPS = {"pose2d": slice(0, 4), "depth": slice(4, 6), "obj": slice(6, 8)}
# One thread: on a busy 2-core machine two torch threads make these many small convolutions ~20x slower.
SMALL = {"stages": 2, "layers": 5, "channels": 16, "dropout": 0.1, "lr": 5e-3, "epochs": 3, "threads": 1}


def flip_flop(T: int, seed: int, flip_labels: bool = False):
    """Label = running sum of feature 0, which is +1 where an 'on' segment starts and -1 where it ends.

    Between those frames feature 0 is 0 whatever the label and the other features are noise,
    so a frame on its own says almost nothing: only temporal context solves it.
    """
    rng = np.random.default_rng(seed)
    lengths = rng.integers(8, 26, size=T // 8 + 2)
    y = np.repeat(np.arange(len(lengths)) % 2, lengths)[:T]
    X = rng.normal(0, 1, size=(T, 8)).astype(np.float32)
    X[:, 0] = np.diff(y, prepend=0)
    X[:, 1:] = X[:, 1:] * 30 + 200  # raw scale: standardisation must cope
    X[:, 1:][rng.random((T, 7)) < 0.05] = np.nan
    y = 1 - y if flip_labels else y
    return X, y.astype(np.int64)


TRAIN = [flip_flop(T, s) for s, T in enumerate((300, 260, 340, 280))]
VAL = [flip_flop(300, 10), flip_flop(250, 11)]
ANTI_VAL = [flip_flop(300, 10, flip_labels=True)]  # labels contradict training: val loss rises


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def fit(hp=None, seed=0, train=TRAIN, val=VAL, **kw):
    clf = build_classifier("mstcn", 2, GROUPS, {**SMALL, **(hp or {})}, seed=seed)
    history = clf.fit(train, val, progress=False, **kw)
    return clf, history


def accuracy(predict, recs=VAL) -> float:
    return float(np.mean(np.concatenate([predict(X).argmax(1) == y for X, y in recs])))


def net(causal: bool, seed: int = 0, **kw) -> MSTCN:
    torch.manual_seed(seed)
    return MSTCN(8, 3, **{"stages": 2, "layers": 4, "channels": 8, "causal": causal, **kw}).eval()


# ----------------------------------------------------------------------------- the net


def test_shapes_and_receptive_fields():
    m = MSTCN(59, 8)  # the paper's 4 stages x 10 layers x 64 channels
    out = m(torch.randn(3, 50, 59))
    assert len(out) == 4 and all(o.shape == (3, 50, 8) for o in out)
    assert m.stages[0].conv_in.in_channels == 59 and all(s.conv_in.in_channels == 8 for s in m.stages[1:])
    assert [layer.dilation for layer in m.stages[0].layers] == [2**i for i in range(10)]
    assert (m.past_context, m.future_context) == (4 * 1023, 4 * 1023)
    c = MSTCN(59, 8, causal=True)
    assert (c.past_context, c.future_context) == (4 * 2046, 0)
    assert sum(p.numel() for p in m.parameters()) == sum(p.numel() for p in c.parameters())
    with pytest.raises(ValueError, match=r"expected \(batch, frames > 0, 59\)"):
        m(torch.randn(50, 59))
    with pytest.raises(ValueError, match="stages"):
        MSTCN(59, 8, stages=0)
    with pytest.raises(ValueError, match="causal"):
        MSTCN(59, 8, causal="yes")


def test_causal_prediction_at_t_ignores_later_frames_exactly():
    m = net(causal=True)
    x = torch.randn(1, 80, 8)
    base = m(x)
    for t in (0, 17, 40, 79):
        changed = x.clone()
        changed[0, t + 1 :] = torch.randn(80 - t - 1, 8) * 5
        for a, b in zip(base, m(changed)):  # every stage, not only the last
            assert torch.equal(a[0, : t + 1], b[0, : t + 1])
    # and its reach into the past is exactly past_context frames (2 stages x 2 x (2^4 - 1) = 60)
    assert m.past_context == 60
    poked = x.clone()
    poked[0, 5] += 3.0
    diff = (m(poked)[-1] - base[-1]).abs().sum(-1)[0]
    assert torch.all(diff[:5] == 0) and torch.all(diff[5 + 61 :] == 0)
    assert diff[5 + 56 : 5 + 61].sum() > 0  # the bound is tight (a dead ReLU may hide its last frame)


def test_non_causal_prediction_sees_later_frames():
    m = net(causal=False)
    x = torch.randn(1, 80, 8)
    changed = x.clone()
    changed[0, 60:] += 3.0
    assert not torch.equal(m(x)[-1][0, :60], m(changed)[-1][0, :60])
    assert m.future_context == 30
    diff = (m(changed)[-1] - m(x)[-1]).abs().sum(-1)[0]
    assert torch.all(diff[: 60 - 30] == 0) and diff[60 - 30 : 60 - 25].sum() > 0


@pytest.mark.parametrize("causal", [False, True])
def test_a_padded_batch_gives_each_recording_its_own_logits(causal):
    m = net(causal)
    a, b = torch.randn(37, 8), torch.randn(90, 8)
    x, y, mask = pad_batch([(a, torch.zeros(37, dtype=torch.int64)), (b, torch.ones(90, dtype=torch.int64))])
    assert x.shape == (2, 90, 8) and mask.sum() == 127 and (y[0, 37:] == -100).all()
    batched = m(x, mask)[-1]
    torch.testing.assert_close(batched[0, :37], m(a[None])[-1][0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(batched[1], m(b[None])[-1][0], rtol=1e-5, atol=1e-5)
    assert torch.all(batched[0, 37:] == 0)


@pytest.mark.parametrize("causal", [False, True])
def test_dilations_longer_than_the_recording_use_the_one_live_tap(causal):
    torch.manual_seed(0)
    layer = DilatedResidualLayer(4, dilation=8, dropout=0.0, causal=causal).eval()
    h = torch.randn(1, 4, 6)  # 6 frames < dilation 8
    conv = layer.conv_dilated
    full = F.conv1d(F.pad(h, (16, 0)) if causal else F.pad(h, (8, 8)), conv.weight, conv.bias, dilation=8)
    expected = h + layer.conv_1x1(torch.relu(full))
    torch.testing.assert_close(layer(h, None), expected, rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- the loss


def test_smoothing_loss_matches_a_hand_computation():
    logits = torch.tensor([[[0.0, 0.0], [2.0, 0.0], [-20.0, 0.0], [-20.0, 0.0]]], requires_grad=True)
    # log-probabilities by hand: [0, 0] -> (-ln 2, -ln 2); [2, 0] -> (2 - L, -L) with L = ln(1 + e^2);
    # [-20, 0] -> (-20 - e, -e) with e = ln(1 + e^-20) (about 2e-9)
    L, e = math.log(1 + math.e**2), math.log1p(math.exp(-20))
    pair01 = (2 - L + math.log(2)) ** 2 + (-L + math.log(2)) ** 2
    pair12 = min((-20 - e - (2 - L)) ** 2, 16.0) + (-e + L) ** 2  # the class-0 jump of ~19.9 is cut at tau^2
    pair23 = 0.0
    assert (-20 - e - (2 - L)) ** 2 > 16
    expected = (pair01 + pair12 + pair23) / (3 * 2)  # mean over 3 pairs x 2 classes
    loss = smoothing_loss(logits, tau=4.0)
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    # gradients: the earlier frame of each pair is detached, and a truncated difference passes none
    loss.backward()
    g = logits.grad[0]
    assert torch.all(g[0] == 0)  # frame 0 is only ever the (detached) earlier frame
    assert g[1].abs().sum() > 0
    assert abs(g[2, 0]) < 1e-6  # untruncated it would be 2 * 19.9 / 6, about 6.6
    # masked: pairs that touch a padded frame do not count
    mask = torch.tensor([[True, True, False, False]])
    assert smoothing_loss(logits, mask, 4.0).item() == pytest.approx(pair01 / 2, rel=1e-6)
    assert smoothing_loss(logits[:, :1], None, 4.0).item() == 0.0  # one frame: no pair


def test_loss_sums_cross_entropy_and_smoothing_over_stages_and_ignores_padding():
    torch.manual_seed(0)
    stages = [torch.randn(2, 6, 3) for _ in range(3)]
    y = torch.randint(0, 3, (2, 6))
    mask = torch.ones(2, 6, dtype=torch.bool)
    mask[1, 4:] = False
    expected = 0.0
    for s in stages:
        ce = F.cross_entropy(torch.cat([s[0], s[1, :4]]), torch.cat([y[0], y[1, :4]]))
        expected += float(ce) + 0.15 * float(smoothing_loss(s, mask, 4.0))
    assert float(mstcn_loss(stages, y, mask, 0.15, 4.0)) == pytest.approx(expected, rel=1e-6)
    junk = [s.clone() for s in stages]
    for s in junk:
        s[1, 4:] = 100.0  # whatever the net says on padded frames
    assert float(mstcn_loss(junk, y, mask, 0.15, 4.0)) == pytest.approx(expected, rel=1e-6)
    assert float(mstcn_loss(stages, y, mask, 0.0)) < expected


# ----------------------------------------------------------------------------- training through the Classifier


@pytest.fixture(scope="module")
def trained():
    """A causal MS-TCN trained on the flip-flop task (padded batches of 2 recordings)."""
    return fit({"epochs": 25, "causal": True, "batch_recordings": 2})


def test_learns_temporal_context_a_framewise_model_cannot_see(trained):
    clf, history = trained
    assert accuracy(clf.predict_proba) > 0.95
    fnn = build_classifier("fnn", 2, GROUPS, {"epochs": 8, "batch_size": 32, "lr": 1e-2, "threads": 1}, seed=0)
    fnn.fit(TRAIN, VAL, progress=False)
    assert accuracy(fnn.predict_proba) < 0.75  # the task really needs the past


def test_history_follows_the_classifier_contract(trained):
    clf, history = trained
    assert [h["epoch"] for h in history] == list(range(1, 26))
    assert all(set(h) == {"epoch", "loss", "acc", "val_loss", "val_acc", "lr"} for h in history)
    assert clf.member_histories == {"": history} and history[-1]["lr"] == pytest.approx(5e-3)
    best = clf.best_epochs[0]
    assert best == int(np.argmin([h["val_loss"] for h in history])) + 1
    # val_* are scored per frame exactly as the predictor predicts
    assert history[best - 1]["val_acc"] == pytest.approx(accuracy(clf.predict_proba), abs=1e-9)
    p = clf.predictor
    assert isinstance(p, SequencePredictor) and isinstance(p, FramewisePredictor) and not p.training
    assert p.causal and p.receptive_field == 1 + 2 * 2 * 31


def test_causal_predictor_ignores_later_frames_and_streams_identically(trained):
    p = trained[0].predictor
    X = VAL[0][0]
    full = p.predict_proba(X)
    for t in (0, 99, 250):
        changed = X.copy()
        changed[t + 1 :] = X[::-1][: len(X) - t - 1]
        np.testing.assert_array_equal(p.predict_proba(changed)[: t + 1], full[: t + 1])
    stream = p.stream()
    np.testing.assert_allclose(stream.run(X), full, rtol=1e-5, atol=1e-6)
    stream.reset()
    np.testing.assert_allclose(stream.run(X[:40]), full[:40], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="frame 40: expected 8 features"):
        stream.step(X[0, :7])


def test_predictor_round_trips_through_torch_save(trained, tmp_path):
    p = trained[0].predictor
    torch.save(p, tmp_path / "model.pt")
    loaded = torch.load(tmp_path / "model.pt", weights_only=False)
    X = VAL[1][0]
    np.testing.assert_array_equal(loaded.predict_proba(X), p.predict_proba(X))
    with torch.no_grad():  # forward == predict_proba, on raw features
        np.testing.assert_allclose(loaded(torch.from_numpy(X)).numpy(), p.predict_proba(X), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(loaded.stream().run(X[:30]), p.predict_proba(X[:30]), rtol=1e-5, atol=1e-6)


def test_one_prediction_per_frame_shorter_than_the_receptive_field(trained):
    p = trained[0].predictor
    X = VAL[0][0]
    for T in (1, 2, 5, 63):
        probs = p.predict_proba(X[:T])
        assert probs.shape == (T, 2)
        np.testing.assert_allclose(probs.sum(1), 1, rtol=1e-5)
    # causal: a prefix predicts its frames as the whole recording does (to float32 rounding: oneDNN picks
    # its convolution kernel by length and CPU, so the last bits can differ; a non-causal net differs by far more)
    np.testing.assert_allclose(p.predict_proba(X[:5]), p.predict_proba(X)[:5], rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match=r"expected one recording's features \(frames, 8\)"):
        p.predict_proba(X[:0])


def test_nan_reads_as_the_training_mean(trained):
    p = trained[0].predictor
    X = VAL[0][0].copy()
    X[10:20, 3] = np.nan
    filled = X.copy()
    filled[10:20, 3] = p.mean[3].item()
    np.testing.assert_allclose(p.predict_proba(X), p.predict_proba(filled), rtol=1e-6, atol=1e-7)


def test_non_causal_model_trains_on_one_frame_recordings_and_refuses_to_stream():
    train = TRAIN[:2] + [(TRAIN[2][0][:1], TRAIN[2][1][:1])]  # a 1-frame recording: no smoothing pair
    clf, history = fit({"epochs": 2, "layers": 3}, train=train)
    assert all(math.isfinite(h["loss"]) for h in history)
    assert clf.predictor.receptive_field == 1 + 2 * 7 and clf.predictor.net.future_context == 14
    with pytest.raises(ValueError, match="needs a causal MS-TCN.*looks 14 frames ahead"):
        clf.predictor.stream()
    with pytest.raises(TypeError, match="SequencePredictor"):
        CausalStream(object())


def test_fits_are_deterministic_under_the_seed():
    a, ha = fit({"epochs": 2})
    b, hb = fit({"epochs": 2})
    assert ha == hb
    sa, sb = a.predictor.state_dict(), b.predictor.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    _, hc = fit({"epochs": 2}, seed=1)
    assert hc != ha
    assert a.fit(TRAIN, VAL, progress=False) == ha  # a refit restarts from the seed's weights


def test_early_stopping_keeps_the_best_epoch():
    clf, history = fit({"epochs": 30, "patience": 2}, val=ANTI_VAL)
    assert len(history) < 30 and len(history) == clf.best_epochs[0] + 2
    np.testing.assert_allclose(
        history[clf.best_epochs[0] - 1]["val_acc"], accuracy(clf.predict_proba, ANTI_VAL), atol=1e-9
    )


def test_progress_bar_names_the_model(capsys):
    fit({"epochs": 1, "layers": 2}, train=TRAIN[:1])
    assert capsys.readouterr().err == ""
    build_classifier("mstcn", 2, GROUPS, {**SMALL, "epochs": 1, "layers": 2}, seed=0).fit(TRAIN[:1], VAL, progress=True)
    err = capsys.readouterr().err
    assert "mstcn" in err and "val_acc" in err


def test_hyper_parameters_are_checked_and_shared_keys_reported():
    assert "mstcn" in registry.names()
    for key, bad in (
        ("stages", 0),
        ("layers", 1.5),
        ("channels", -1),
        ("batch_recordings", 0),
        ("smooth_weight", -0.1),
        ("smooth_tau", 0),
        ("causal", "yes"),
        ("dropout", 1.0),
    ):
        with pytest.raises(ValueError, match=f"mstcn: hyper-parameter {key}="):
            build_classifier("mstcn", 2, GROUPS, {key: bad}, seed=0)
    clf = build_classifier("mstcn", 2, GROUPS, {"batch_size": 32, "window": 3, "layers": 2}, seed=0)
    assert clf.ignored_hparams == ["batch_size", "window"]
    assert build_classifier("fnn", 2, GROUPS, {"stages": 3}, seed=0).ignored_hparams == ["stages"]
    with pytest.raises(RuntimeError, match="fit"):
        _ = clf.predictor


@pytest.mark.parametrize("task", ["ech", "ccd", "some_new_task"])
def test_parameter_files_configure_the_paper_model(task):
    hp = model_hparams(load_hparams(task, "mstcn"))
    clf = build_classifier("mstcn", 8, GROUPS, hp, seed=int(hp.get("seed", 0)))
    assert (clf.hparams["stages"], clf.hparams["layers"], clf.hparams["channels"]) == (4, 10, 64)
    assert clf.hparams["smooth_weight"] == 0.15 and clf.hparams["smooth_tau"] == 4 and clf.hparams["lr"] == 5e-4
    assert clf.hparams["causal"] is False and clf.ignored_hparams == ["align", "label_rule"]
    quick = load_hparams(task, "mstcn", profile="quick")
    assert quick["epochs"] < hp["epochs"]


@pytest.mark.slow  # MLflow logging and figures: ~10-25 s
def test_end_to_end_through_run_experiment_and_mlflow(tiny_ech, mlflow_store):
    from har_utils.experiments.experiment import run_experiment
    from har_utils.live.streaming import load_model

    res = run_experiment(
        tiny_ech,
        "mstcn",
        features="all",
        progress=False,
        max_recording_figures=1,
        threads=1,
        overrides={"epochs": 2, "stages": 2, "layers": 6, "channels": 16, "causal": True},
    )
    test_id = res.folds[0].fold.test[0]
    rec = tiny_ech.recordings[test_id]
    assert list(res.predictions["frame"]) == list(rec.frames)
    model = load_model(f"runs:/{res.run_id}/model").predictor
    cols = [c for c in model.feature_names]
    probs = res.predictions[[f"prob.{c}" for c in tiny_ech.classes]].to_numpy()
    np.testing.assert_allclose(model.predict_proba(rec.matrix(cols)), probs, atol=1e-6)
    np.testing.assert_allclose(model.stream().run(rec.matrix(cols)[:50]), probs[:50], atol=1e-5)


def test_learns_real_openpose_actions_with_transitions(shared_data):
    """Real COCO-18 OpenPose joints labelled stand/walk/squat/wave (see data SOURCES.md), cut into
    40-frame pieces and joined in random order into recordings, so every recording has transitions."""
    import pandas as pd

    csv = shared_data / "coco18_csv" / "stand_walk_squat_wave.csv"
    if not csv.is_file():
        pytest.skip(f"real data not available at {csv}")
    table = pd.read_csv(csv)
    classes = list(dict.fromkeys(table["class"]))
    X = table.drop(columns="class").to_numpy(np.float32)
    X[X == 0] = np.nan  # OpenPose writes missing joints as 0
    y = table["class"].map({c: i for i, c in enumerate(classes)}).to_numpy(np.int64)

    def recordings(first_part: bool, n: int, seed: int):
        # rows are grouped by class in time order: the first 3/4 of each block train, the rest validate
        pieces = []
        for c in range(len(classes)):
            idx = np.flatnonzero(y == c)
            idx = idx[: int(len(idx) * 0.75)] if first_part else idx[int(len(idx) * 0.75) :]
            pieces += [idx[s : s + 40] for s in range(0, len(idx), 40)]
        order = np.random.default_rng(seed).permutation(len(pieces))
        return [
            (X[ids], y[ids]) for ids in (np.concatenate([pieces[i] for i in part]) for part in np.array_split(order, n))
        ]

    train, val = recordings(True, 6, 0), recordings(False, 2, 1)
    clf = build_classifier(
        "mstcn",
        len(classes),
        {"pose2d": slice(0, 36)},
        {
            "stages": 2,
            "layers": 6,
            "channels": 32,
            "dropout": 0.2,
            "lr": 5e-3,
            "epochs": 15,
            "causal": True,
            "threads": 1,
        },
        seed=0,
    )
    clf.fit(train, val, progress=False)
    assert accuracy(clf.predict_proba, val) > 0.85
