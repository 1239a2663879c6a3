"""Training loop: learning, determinism, best-epoch restore, early stopping, schedule, input checks."""

import json
import math

import numpy as np
import pytest
import torch

from har_utils.models.registry import THESIS_MODELS
from har_utils.models.train import build_classifier
from shared_data import COCO18_CSV as CSV

GROUPS = {"pose2d": slice(0, 4), "depth": slice(4, 6), "obj": slice(6, 8)}
PATTERNS = np.array([[1, 1, -1, -1, 1, -1, 1, 0], [-1, 1, 1, -1, -1, 1, 0, 1], [1, -1, 1, 1, 1, 1, 1, 1]], np.float32)


def toy(T: int, seed: int, permute=None):
    """Segments of one class each; the class is the sign pattern of the features."""
    rng = np.random.default_rng(seed)
    y = np.repeat(rng.integers(0, 3, size=T // 15 + 1), 15)[:T]
    X = PATTERNS[y] * rng.uniform(0.3, 2.0, size=(T, 8)).astype(np.float32) + rng.normal(0, 0.1, (T, 8))
    X = (X * 100 + 250).astype(np.float32)  # raw scale: standardisation must cope
    X[rng.random(X.shape) < 0.05] = np.nan
    if permute is not None:
        y = np.asarray(permute)[y]
    return X, y.astype(np.int64)


TRAIN = [toy(240, s) for s in range(3)]
VAL = [toy(200, 10)]
ANTI_VAL = [toy(200, 11, permute=[1, 2, 0])]  # labels contradict training: val loss rises
FAST = {"epochs": 4, "batch_size": 32, "lr": 1e-2, "window": 4, "windows": [2, 5], "dropout": 0.1}


def fit(name, hp=None, seed=0, train=TRAIN, val=VAL, **kw):
    clf = build_classifier(name, 3, GROUPS, {**FAST, **(hp or {})}, seed=seed)
    history = clf.fit(train, val, progress=False, **kw)
    return clf, history


def val_acc(clf, recs=VAL):
    return np.mean(np.concatenate([clf.predict_proba(X).argmax(1) == y for X, y in recs]))


@pytest.mark.parametrize("name", THESIS_MODELS)
def test_each_model_learns_a_separable_problem(name):
    clf, history = fit(name)
    assert val_acc(clf) > 0.9
    probs = clf.predict_proba(VAL[0][0])
    assert probs.shape == (200, 3)
    np.testing.assert_allclose(probs.sum(1), 1, rtol=1e-5)


def test_history_has_one_entry_per_epoch_and_matches_callback():
    seen = []
    clf, history = fit("lstm1s", on_epoch=lambda e, row: seen.append((e, row)))
    assert [h["epoch"] for h in history] == [1, 2, 3, 4]
    assert set(history[0]) == {"epoch", "loss", "acc", "val_loss", "val_acc", "lr"}
    assert seen == [(h["epoch"], h) for h in history]
    assert clf.member_histories == {"": history}
    # val_acc is scored per frame with the end-aligned windows, like predict_proba does
    best = clf.best_epochs[0]
    assert history[best - 1]["val_acc"] == pytest.approx(val_acc(clf), abs=1e-9)


def test_ts_lstm_trains_members_separately_with_prefixed_history():
    clf, history = fit("tslstm", {"epochs": 2})
    assert [h["epoch"] for h in history] == [1, 2, 1, 2]
    assert set(history[0]) == {"epoch", "w2/loss", "w2/acc", "w2/val_loss", "w2/val_acc", "w2/lr"}
    assert "w5/val_acc" in history[2]
    assert list(clf.member_histories) == ["w2", "w5"] and clf.predictor.windows == (2, 5)
    assert clf.member_histories["w5"][0]["val_acc"] == history[2]["w5/val_acc"]
    assert set(clf.member_histories["w5"][0]) == {"epoch", "loss", "acc", "val_loss", "val_acc", "lr"}


def test_fits_are_deterministic_under_the_seed():
    a, ha = fit("lstm3s", {"epochs": 2})
    b, hb = fit("lstm3s", {"epochs": 2})
    assert ha == hb
    sa, sb = a.predictor.state_dict(), b.predictor.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    _, hc = fit("lstm3s", {"epochs": 2}, seed=1)
    assert hc != ha
    # fit() restarts from the seed's weights, so refitting the same object repeats itself too
    assert a.fit(TRAIN, VAL, progress=False) == ha


def test_best_epoch_weights_are_restored():
    probe = ANTI_VAL[0][0]
    snapshots = []
    clf = build_classifier("fnn", 3, GROUPS, {**FAST, "epochs": 6}, seed=0)
    history = clf.fit(
        TRAIN, ANTI_VAL, progress=False, on_epoch=lambda e, row: snapshots.append(clf.predictor.predict_proba(probe))
    )
    losses = [h["val_loss"] for h in history]
    best = clf.best_epochs[0]
    assert best == int(np.argmin(losses)) + 1 and best < len(history)  # not simply the last epoch
    np.testing.assert_array_equal(clf.predict_proba(probe), snapshots[best - 1])
    assert not np.array_equal(clf.predict_proba(probe), snapshots[-1])


def test_monitor_val_acc_keeps_the_most_accurate_epoch():
    clf, history = fit("lstm1s", {"epochs": 5, "monitor": "val_acc", "lr": 3e-3})
    accs = [h["val_acc"] for h in history]
    assert clf.best_epochs[0] == int(np.argmax(accs)) + 1
    assert val_acc(clf) == pytest.approx(max(accs), abs=1e-9)


def test_early_stopping_stops_after_patience_epochs_without_improvement():
    clf, history = fit("fnn", {"epochs": 40, "patience": 2}, val=ANTI_VAL)
    assert len(history) < 40
    assert len(history) == clf.best_epochs[0] + 2


def test_without_validation_all_epochs_run_and_last_weights_stay():
    probe = TRAIN[0][0]
    snapshots = []
    clf = build_classifier("lstm1s", 3, GROUPS, {**FAST, "epochs": 3, "patience": 1}, seed=0)
    history = clf.fit(
        TRAIN, [], progress=False, on_epoch=lambda e, row: snapshots.append(clf.predictor.predict_proba(probe))
    )
    assert len(history) == 3 and all(math.isnan(h["val_loss"]) and math.isnan(h["val_acc"]) for h in history)
    assert clf.best_epochs == [None]
    np.testing.assert_array_equal(clf.predict_proba(probe), snapshots[-1])


def test_exponential_decay_per_optimizer_step():
    # 720 frames / batch 100 -> 8 steps per epoch; lr * rate ** (steps / decay_steps), not staircase
    _, history = fit("fnn", {"epochs": 2, "batch_size": 100, "lr": 0.01, "decay_steps": 10, "decay_rate": 0.5})
    assert history[0]["lr"] == pytest.approx(0.01 * 0.5 ** (8 / 10))
    assert history[1]["lr"] == pytest.approx(0.01 * 0.5 ** (16 / 10))
    _, constant = fit("lstm1s", {"epochs": 1, "decay_steps": None})
    assert constant[0]["lr"] == pytest.approx(1e-2)


def test_progress_bar_only_when_asked(capsys):
    clf = build_classifier("fnn", 3, GROUPS, {**FAST, "epochs": 1}, seed=0)
    clf.fit(TRAIN, VAL, progress=False)
    assert capsys.readouterr().err == ""
    clf.fit(TRAIN, VAL, progress=True)
    err = capsys.readouterr().err
    assert "fnn" in err and "val_acc" in err


def test_threads_setting_is_applied():
    fit("fnn", {"epochs": 1, "threads": 2})
    assert torch.get_num_threads() == 2
    fit("fnn", {"epochs": 1})  # unset: one thread (train.DEFAULT_THREADS says why)
    assert torch.get_num_threads() == 1


def test_bad_names_and_hyper_parameters():
    with pytest.raises(ValueError, match=r"unknown model 'gru'.*'fnn', 'lstm1s', 'lstm3s', 'tslstm'"):
        build_classifier("gru", 3, GROUPS, {}, seed=0)
    with pytest.raises(ValueError, match=r"unknown hyper-parameters \['learning_rate'\]"):
        build_classifier("fnn", 3, GROUPS, {"learning_rate": 1e-3}, seed=0)
    with pytest.raises(ValueError, match="batch_size=0"):
        build_classifier("lstm1s", 3, GROUPS, {"batch_size": 0}, seed=0)
    with pytest.raises(ValueError, match="windows"):
        build_classifier("tslstm", 3, GROUPS, {"windows": [3, 3]}, seed=0)
    with pytest.raises(ValueError, match="monitor"):
        build_classifier("fnn", 3, GROUPS, {"monitor": "val_f1"}, seed=0)
    with pytest.raises(ValueError, match="seed"):
        build_classifier("fnn", 3, GROUPS, {"seed": 1}, seed=0)
    with pytest.raises(ValueError, match=r"at least two feature groups.*\['pose2d'\]"):
        build_classifier("lstm3s", 3, {"pose2d": slice(0, 8)}, {}, seed=0)
    # keys another model uses are accepted and reported, so one shared block feeds all models
    assert build_classifier("fnn", 3, GROUPS, {"window": 3, "dropout": 0.1}, seed=0).ignored_hparams == [
        "dropout",
        "window",
    ]


def test_bad_recordings_name_the_problem():
    clf = build_classifier("lstm1s", 3, GROUPS, FAST, seed=0)
    X, y = TRAIN[0]
    with pytest.raises(ValueError, match="no training recordings"):
        clf.fit([], VAL, progress=False)
    bad = y.copy()
    bad[17] = 3
    with pytest.raises(ValueError, match="train recording 1: label 3 at frame 17"):
        clf.fit([TRAIN[0], (X, bad)], VAL, progress=False)
    with pytest.raises(ValueError, match=r"val recording 0: X has shape \(240, 7\)"):
        clf.fit(TRAIN, [(X[:, :7], y)], progress=False)
    with pytest.raises(ValueError, match="y has shape"):
        clf.fit([(X, y[:-1])], VAL, progress=False)
    inf = X.copy()
    inf[5, 2] = np.inf
    with pytest.raises(ValueError, match="column 2 is infinite at frame 5"):
        clf.fit([(inf, y)], VAL, progress=False)
    with pytest.raises(RuntimeError, match="fit"):
        _ = build_classifier("fnn", 3, GROUPS, {}, seed=0).predictor


def test_learns_real_openpose_actions():
    """Real COCO-18 OpenPose joints labelled stand/walk/squat/wave (see data SOURCES.md)."""
    if not CSV.is_file():
        pytest.skip(f"real data not available at {CSV}")
    import pandas as pd

    table = pd.read_csv(CSV)
    classes = list(dict.fromkeys(table["class"]))
    X = table.drop(columns="class").to_numpy(np.float32)
    X[X == 0] = np.nan  # OpenPose writes missing joints as 0
    y = table["class"].map({c: i for i, c in enumerate(classes)}).to_numpy(np.int64)
    # The rows are grouped by class in time order: train on the first 3/4 of each block, validate on the rest.
    train, val = [], []
    for c in range(len(classes)):
        idx = np.flatnonzero(y == c)
        k = int(len(idx) * 0.75)
        train.append((X[idx[:k]], y[idx[:k]]))
        val.append((X[idx[k:]], y[idx[k:]]))
    clf = build_classifier(
        "lstm1s", 4, {"pose2d": slice(0, 36)}, {"epochs": 6, "batch_size": 64, "window": 5, "dropout": 0.1}, seed=0
    )
    clf.fit(train, val, progress=False)
    assert val_acc(clf, val) > 0.95


def test_window_models_train_on_the_scored_frames_label_by_default():
    from har_utils.core.windows import window_labels
    from har_utils.models.train import _WindowBatches

    clf = build_classifier("lstm1s", 3, GROUPS, FAST, seed=0)
    assert clf.hparams["label_rule"] == "last" and clf.hparams["align"] == "end"
    y = TRAIN[0][1]
    data = _WindowBatches(7, [TRAIN[0]], clf.hparams, 3)
    np.testing.assert_array_equal(data.labels.numpy(), y)  # the end frame's label
    thesis = _WindowBatches(7, [TRAIN[0]], {**clf.hparams, "label_rule": "majority"}, 3)
    np.testing.assert_array_equal(thesis.labels.numpy(), window_labels(y, 7, 3, "majority"))
    assert (thesis.labels.numpy() != y).any()  # it trails the boundaries


def test_centre_aligned_model_scores_each_frame_on_the_window_centred_on_it():
    from har_utils.core.windows import end_aligned_windows
    from har_utils.live.streaming import StreamingRecognizer

    clf, _ = fit("lstm1s", {"align": "center", "label_rule": "middle", "window": 5, "epochs": 2})
    p = clf.predictor
    assert p.align == "center" and p.lookaheads() == [2] and not p.streamable
    X = VAL[0][0]
    z = p.standardise(torch.tensor(X))
    windows = torch.tensor(np.array(end_aligned_windows(z.numpy(), 5, align="center")))
    with torch.no_grad():
        expect = torch.softmax(p.nets[0](windows), dim=-1).numpy()
    np.testing.assert_allclose(p.predict_proba(X), expect, atol=1e-6)
    np.testing.assert_allclose(p.predict_proba(X, chunk=37), expect, atol=1e-6)  # chunks see future context
    with pytest.raises(ValueError, match="centre-aligned window .* cannot run live"):
        StreamingRecognizer(p)
    with pytest.raises(ValueError, match="label_rule=last trains it on its end frame"):
        build_classifier("lstm1s", 3, GROUPS, {**FAST, "align": "center"}, seed=0)
    with pytest.raises(ValueError, match="align='middle' must be one of"):
        build_classifier("lstm1s", 3, GROUPS, {**FAST, "align": "middle"}, seed=0)


@pytest.mark.parametrize("window,align", [(None, "end"), (1, "end"), (4, "end"), (5, "center")])
def test_batches_gathered_from_the_frame_tensor_are_the_window_index_batches(window, align):
    from har_utils.core.windows import WindowIndex
    from har_utils.models.train import _WindowBatches

    hp = {
        **build_classifier("lstm1s", 3, GROUPS, FAST, seed=0).hparams,
        "align": align,
        "label_rule": "middle" if align == "center" else "last",
    }
    data = _WindowBatches(window, TRAIN, hp, 3)
    idx = np.random.default_rng(0).permutation(data.n_items)[:50]
    xb = data.gather(torch.from_numpy(idx))
    if window is None:
        expect = np.concatenate([X for X, _ in TRAIN])[idx]
    else:
        expect = WindowIndex([X for X, _ in TRAIN], window, align)[idx]
        assert xb.transpose(0, 1).is_contiguous()  # time-major in memory, as the LSTM reads it
    np.testing.assert_array_equal(xb.numpy(), expect)  # NaN where the recordings have NaN


def test_a_non_finite_step_stops_the_fit_before_the_weights_are_spoilt():
    """Issue 25: the fit stops at the first non-finite loss or gradient, naming model, epoch and batch,
    as a HarError (the CLI's one-line error); the weights are those of before that step."""
    from har_utils.core.errors import HarError
    from har_utils.models.train import TrainingDiverged

    clf = build_classifier("fnn", 3, GROUPS, {**FAST, "lr": 1e35}, seed=0)
    with pytest.raises(TrainingDiverged, match=r"fnn: training diverged in epoch 1, batch 2 of \d+: the loss is"):
        clf.fit(TRAIN, VAL, progress=False)
    assert issubclass(TrainingDiverged, HarError)


def test_a_model_with_non_finite_weights_is_never_written(tmp_path):
    from har_utils.models.model_file import ModelFileError, save_model

    clf = build_classifier(
        "fnn",
        3,
        GROUPS,
        {**FAST, "epochs": 1},
        seed=0,
        class_names=["a", "b", "c"],
        feature_names=[f"f{i}" for i in range(8)],
    )
    clf.fit(TRAIN, VAL, progress=False)
    with torch.no_grad():
        next(clf._members[0].net.parameters())[0, 0] = float("nan")
    with pytest.raises(ModelFileError, match=r"not written: the weights \['nets.0.net.0.weight'\] hold NaN"):
        save_model(tmp_path / "m", clf)
    assert not (tmp_path / "m").exists()


def test_balance_draws_every_class_alike_often_and_sequence_models_refuse_it():
    from har_utils.models.hparams import HparamsError
    from har_utils.models.train import _WindowBatches, epoch_order

    y = np.array([0] * 900 + [1] * 90 + [2] * 10)  # rest, a short phase, a rare one
    recs = [(np.zeros((len(y), 3), dtype=np.float32), y)]
    data = _WindowBatches(None, recs, {"batch_size": 32, "align": "end"}, 3)
    plain = epoch_order(data, {"shuffle": True}, torch.Generator().manual_seed(0))
    assert sorted(plain) == list(range(len(y)))  # a permutation: every frame once
    drawn = epoch_order(data, {"shuffle": True, "balance": True}, torch.Generator().manual_seed(0))
    assert len(drawn) == len(y)
    share = np.bincount(y[drawn], minlength=3) / len(y)
    np.testing.assert_allclose(share, 1 / 3, atol=0.05)  # against 0.90 / 0.09 / 0.01 in the data
    again = epoch_order(data, {"shuffle": True, "balance": True}, torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(drawn, again)  # seeded
    with pytest.raises(HparamsError, match="whole recordings"):
        build_classifier("mstcn", 3, {"pose2d": slice(0, 4)}, {"balance": True}, 0)
    with pytest.raises(HparamsError, match="balance"):
        build_classifier("fnn", 3, {"pose2d": slice(0, 4)}, {"balance": "yes"}, 0)


def test_members_is_a_seed_ensemble_averaged_offline_in_the_model_file_and_live(tmp_path):
    from har_utils.live.streaming import StreamingRecognizer
    from har_utils.models.hparams import HparamsError
    from har_utils.models.model_file import ModelFileError, read_predictor, save_model

    single, _ = fit("fnn")
    one, _ = fit("fnn", {"members": 1})
    X = VAL[0][0]
    np.testing.assert_array_equal(one.predictor.predict_proba(X), single.predictor.predict_proba(X))  # the default
    clf = build_classifier("fnn", 3, GROUPS, {**FAST, "members": 3}, 0, list("abc"), [f"f{i}" for i in range(8)])
    history = clf.fit(TRAIN, VAL, progress=False)
    p = clf.predictor
    assert len(p.nets) == 3 and clf.windows == [None] * 3 and len(clf.best_epochs) == 3
    assert list(clf.member_histories) == ["m1", "m2", "m3"] and len(history) == 3 * FAST["epochs"]
    assert {"m1/val_loss", "m3/loss"} <= {k for row in history for k in row}  # each copy logs its own curves
    w = [net.net[0].weight for net in p.nets]
    assert not torch.equal(w[0], w[1]) and not torch.equal(w[1], w[2])  # each copy its own initial weights
    with torch.no_grad():
        z = p.standardise(torch.tensor(p.prepare(X)))
        by_hand = torch.stack([torch.softmax(net(z), dim=-1) for net in p.nets]).mean(dim=0).numpy()
    offline = p.predict_proba(X)
    np.testing.assert_allclose(offline, by_hand, atol=1e-6)  # the members' probabilities, averaged
    assert not np.allclose(offline, torch.softmax(p.nets[0](z), dim=-1).detach().numpy(), atol=1e-3)
    again, _ = fit("fnn", {"members": 3})
    np.testing.assert_array_equal(again.predictor.predict_proba(X), offline)  # seeded
    folder = save_model(tmp_path / "m", clf)
    loaded = read_predictor(folder)
    np.testing.assert_array_equal(loaded.predict_proba(X), offline)
    manifest = json.loads((folder / "har_model.json").read_text())
    for edited in (10**6, 0):  # an edited count is refused before any net is built
        (folder / "har_model.json").write_text(
            json.dumps({**manifest, "hparams": {**manifest["hparams"], "members": edited}})
        )
        with pytest.raises(
            ModelFileError, match=f"hparams.members must be an integer from 1 to the 3 nets, got {edited}"
        ):
            read_predictor(folder)
    np.testing.assert_allclose(StreamingRecognizer(loaded).predict_stream(X), offline, atol=1e-5)
    ts, history = fit("tslstm", {"members": 2, "epochs": 1})
    assert ts.windows == [2, 5, 2, 5] and list(ts.member_histories) == ["m1.w2", "m1.w5", "m2.w2", "m2.w5"]
    with pytest.raises(HparamsError, match="sequence model's predictor"):
        build_classifier("mstcn", 3, GROUPS, {"members": 2}, 0)
    for bad in (0, True, 2.0):
        with pytest.raises(HparamsError, match="members"):
            build_classifier("fnn", 3, GROUPS, {"members": bad}, 0)
