"""Speed and memory of the four models and of the windowing, on ECH-sized data.

    python benchmarks/bench_models.py [--frames 19900] [--epochs 5] [--rounds 3] [--json out.json]

Data: the project simulator `har_utils.sim.simulator.write_synthetic_dataset("ech", ...)` when
it is importable, else arrays generated here with the same shape as the thesis's ECH
set (59 features = 36 pose + 18 depth + 5 objects, 8 classes in a fixed action order
with handovers, 20 recordings of ~1000 frames, NaN gaps; split 17 train / 2 val / 1
test recordings). Hyper-parameters: the thesis's ECH tables (batch 32 for the FNN, 512
for the LSTMs, windows 3 and [3, 7, 12, 15]); only the epoch count is shortened.

Printed per model: seconds per training epoch (including the per-epoch validation
pass; TS-LSTM: all four members), timed the same way on both sides as the mean interval between
consecutive epoch ends (from the 1st to the last epoch's end, so each fit's one-off set-up before
its first epoch - standardisation and windowing here, Keras' data adapter there - counts on
neither side; the whole fit's seconds / epochs are printed beside it), and, for the LSTMs, of the
same fit through nn.LSTM
instead of the fused training kernel (`har_utils.models.lstm_kernel`, HAR_LSTM_KERNEL=0),
offline inference time per frame (a whole test recording in one call), online latency
(one call per new frame on the last receptive-field frames, median), and peak memory: the
process's resident set size (RSS, psutil, sampled every 5 ms) during fit, as the rise
above the RSS before fit.
Then the windowing: Algorithm 1 (`loop_windows`) against the strided views
(`end_aligned_windows`, and `WindowIndex` gathering every batch of an epoch).
If Keras 3 is importable (KERAS_BACKEND from the environment, default "torch"), the same
four nets are trained in plain Keras right after each torch model (same data, windows, labels,
hyper-parameters, per-epoch validation and best-on-val_loss weights; TS-LSTM: its four members'
fits summed), for the keras/torch seconds-per-epoch ratio against the >= 3x target (issue 13)
and the Keras val acc beside ours. Timings on a shared machine are noisy (this one's speed drifts by
up to a half over seconds): each model is measured in --rounds torch-then-Keras rounds and its times
and ratios are the rounds' medians, with every round's Keras/torch ratio printed; the load average
is printed with them, and the CPU seconds per epoch beside the wall seconds.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import torch

from har_utils.core.atomic import write_text_atomic
from har_utils.core.features import FEATURE_SETS, depth_columns, group_slices, object_columns, pose2d_columns
from har_utils.core.windows import WindowIndex, end_aligned_windows, loop_windows
from har_utils.models import lstm_kernel
from har_utils.models.hparams import training_defaults
from har_utils.models.nets import fit_standardisation, standardise
from har_utils.models.registry import THESIS_MODELS
from har_utils.models.train import build_classifier

ECH_PIECES = ("roller", "labyrinth_hanger", "shunt_bracket", "bumper_bracket", "anti_opening_device")
# ECH action order (0-based classes): start, then handover before each work piece, final pose.
ECH_ORDER = (0, 1, 2, 1, 3, 1, 4, 1, 5, 1, 6, 7)
ECH_MEAN_FRAMES = (8, 20, 380, 20, 230, 20, 170, 20, 190, 20, 180, 9)  # ~1000 frames per run
TARGET_RATIO = 3.0  # issue 13: every thesis model trains >= 3x faster per epoch than the same Keras model


class PeakRSS:
    """Peak resident set size of this process while the context is open (5 ms sampling)."""

    def __init__(self, interval: float = 0.005):
        self.interval, self.proc = interval, psutil.Process()
        self.baseline = self.peak = 0

    def __enter__(self) -> PeakRSS:
        self.baseline = self.peak = self.proc.memory_info().rss
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self.proc.memory_info().rss)
            self._stop.wait(self.interval)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self.proc.memory_info().rss)


# ----------------------------------------------------------------------------- data


def generated_ech(frames: int, n_recordings: int, seed: int):
    """Random-but-structured ECH-like recordings: class-specific poses, depth, visible pieces."""
    rng = np.random.default_rng(seed)
    n_classes, F = 8, 36 + 18 + 5
    # One operator's base pose and depth, shifted a little per action: classes overlap like real ones do.
    centre = rng.uniform([700, 300], [1200, 900], size=(1, 18, 2)) + rng.normal(0, 10, size=(n_classes, 18, 2))
    depth_mm = rng.uniform(1500, 2300, size=(1, 18)) + rng.normal(0, 30, size=(n_classes, 18))
    visible = np.zeros((n_classes, 5))
    for piece, action in enumerate((2, 3, 4, 5, 6)):  # each work piece shows in its action
        visible[action, piece] = 0.6  # the detector misses some frames
        visible[action + 1 :, piece] = 0.3  # ... and it stays on the plate after
    scale = frames / (n_recordings * sum(ECH_MEAN_FRAMES))
    recs = []
    for _ in range(n_recordings):
        lengths = np.maximum(
            3, (np.array(ECH_MEAN_FRAMES) * scale * rng.uniform(0.7, 1.3, len(ECH_ORDER))).round().astype(int)
        )
        y = np.repeat(ECH_ORDER, lengths)
        T = len(y)
        sway = np.cumsum(rng.normal(0, 1.0, size=(T, 1, 2)), axis=0)  # the whole body drifts
        pose = centre[y] + sway + rng.normal(0, 30, size=(T, 18, 2))
        depth = depth_mm[y] + rng.normal(0, 90, size=(T, 18))
        seen = rng.random((T, 5)) < visible[y]
        obj = np.where(seen, rng.uniform(0.85, 1.0, size=(T, 5)), 0.0)
        X = np.concatenate([pose.reshape(T, 36), depth, obj], axis=1).astype(np.float32)
        X[:, :36][np.repeat(rng.random((T, 18)) < 0.05, 2, axis=1)] = np.nan  # missed joints
        X[:, 36:54][rng.random((T, 18)) < 0.03] = np.nan  # invalid depth pixels
        recs.append((X, y.astype(np.int64)))
    groups = {"pose2d": pose2d_columns(), "depth": depth_columns(), "obj": object_columns(ECH_PIECES)}
    assert sum(len(c) for c in groups.values()) == F
    return recs, groups, n_classes, "generated here (simulator not importable)"


def simulated_ech(frames: int, seed: int):
    """The project simulator's ECH dataset, trimmed to about `frames` frames; None if unavailable."""
    if importlib.util.find_spec("har_utils.sim.simulator") is None:
        return None
    from har_utils.core.dataset import read_dataset
    from har_utils.sim.simulator import write_synthetic_dataset

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ech"
        write_synthetic_dataset("ech", out, seed)
        ds = read_dataset(out)
        groups = ds.feature_groups("all")
        columns = [c for cols in groups.values() for c in cols]
        recs, total = [], 0
        for rid in ds.recording_ids:
            if total >= frames and len(recs) >= 4:
                break
            r = ds.recordings[rid]
            recs.append((r.matrix(columns), r.label_ids(ds.classes)))
            total += len(r)
        return recs, groups, len(ds.classes), f"har_utils.sim.simulator ({len(ds.recording_ids)} recordings written)"


# ----------------------------------------------------------------------------- measurements


class EpochClock:
    """Wall time per epoch as the intervals between consecutive epoch ends of one fit (or one
    ensemble member's fit): `end(epoch)` is called at each epoch's end, epochs counted from 1."""

    def __init__(self):
        self.intervals: list[float] = []
        self._last: tuple[int, float] | None = None

    def end(self, epoch: int) -> None:
        now = time.perf_counter()
        if self._last is not None and epoch == self._last[0] + 1:  # a new member restarts at 1
            self.intervals.append(now - self._last[1])
        self._last = (epoch, now)

    def seconds(self, members: int = 1) -> float:
        """Seconds per epoch; an ensemble's epoch is one epoch of each of its `members`."""
        return members * float(np.mean(self.intervals))


def timed_fit(name: str, n_classes: int, groups, hp: dict, seed: int, train, val):
    """(fitted classifier, seconds, CPU seconds, PeakRSS, EpochClock) after a one-recording warm-up
    fit: torch's first steps in a process pay one-off set-up costs (~1 s) that are not training time."""
    build_classifier(name, n_classes, group_slices(groups), {**hp, "epochs": 1}, seed=seed).fit(
        train[:1], val[:1], progress=False
    )
    clf = build_classifier(name, n_classes, group_slices(groups), hp, seed=seed)
    clock = EpochClock()
    with PeakRSS() as mem:
        t0, c0 = time.perf_counter(), time.process_time()
        clf.fit(train, val, progress=False, on_epoch=lambda epoch, row: clock.end(epoch))
        fit_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    return clf, fit_s, cpu_s, mem, clock


def without_kernel(fn):
    """fn() with the LSTM nets trained through nn.LSTM instead of the fused kernel (models.lstm_kernel)."""
    before = os.environ.get(lstm_kernel.ENV_SWITCH)
    os.environ[lstm_kernel.ENV_SWITCH] = "0"
    lstm_kernel.load.cache_clear()
    try:
        return fn()
    finally:
        if before is None:
            os.environ.pop(lstm_kernel.ENV_SWITCH)
        else:
            os.environ[lstm_kernel.ENV_SWITCH] = before
        lstm_kernel.load.cache_clear()


def time_model(name: str, train, val, test, groups, n_classes: int, epochs: int, seed: int) -> dict:
    hp = {**training_defaults(name), "epochs": epochs, "patience": None}
    nn_lstm = {}
    if name != "fnn" and lstm_kernel.available():  # the same fit through nn.LSTM, just before
        clf, _, _, _, clock = without_kernel(lambda: timed_fit(name, n_classes, groups, hp, seed, train, val))
        nn_lstm = {"nn_lstm_s_per_epoch": clock.seconds(len(clf.windows))}
    clf, fit_s, cpu_s, mem, clock = timed_fit(name, n_classes, groups, hp, seed, train, val)
    s_per_epoch = clock.seconds(len(clf.windows))
    if nn_lstm:
        nn_lstm["kernel_speedup"] = nn_lstm["nn_lstm_s_per_epoch"] / s_per_epoch
    X = test[0][0]
    predictor = clf.predictor
    predictor.predict_proba(X)  # warm-up
    offline = min(_timed(lambda: predictor.predict_proba(X)) for _ in range(3))
    rf = predictor.receptive_field
    latencies = []
    with torch.no_grad():
        xt = torch.tensor(X)  # X may be a read-only pandas view
        for t in range(rf, min(len(X), rf + 200)):
            latencies.append(_timed(lambda: predictor(xt[t - rf + 1 : t + 1])[-1]))
    val_acc = float(np.mean(np.concatenate([clf.predict_proba(Xv).argmax(1) == yv for Xv, yv in val])))
    return {
        "model": name,
        "batch": hp["batch_size"],
        "window": str(clf.windows[0] if len(clf.windows) == 1 else clf.windows),
        "params": clf.n_parameters(),
        "s_per_epoch": s_per_epoch,
        "fit_s_per_epoch": fit_s / epochs,
        "cpu_s_per_epoch": cpu_s / epochs,
        "infer_ms_per_frame": 1000 * offline / len(X),
        "online_ms_per_frame": 1000 * float(np.median(latencies)),
        "peak_rss_mb": mem.peak / 2**20,
        "rss_rise_mb": (mem.peak - mem.baseline) / 2**20,
        "val_acc": val_acc,
        **nn_lstm,
    }


TIMES = (
    "s_per_epoch",
    "cpu_s_per_epoch",
    "fit_s_per_epoch",
    "nn_lstm_s_per_epoch",
    "kernel_speedup",
    "keras_s_per_epoch",
    "keras_cpu_s_per_epoch",
    "keras_fit_s_per_epoch",
    "keras_over_torch",
    "fit_keras_over_torch",
    "cpu_keras_over_torch",
)


def median_of_rounds(rounds: list[dict]) -> dict:
    """One row for a model measured in several torch-then-Keras rounds: each time and each ratio is the
    median over the rounds (a ratio's median is that of the per-round ratios, each measured torch just
    before Keras), the per-round Keras/torch ratios are listed, peak memory is the largest; the rest
    (accuracies, inference) comes from the first round."""
    row = dict(rounds[0])
    for key in TIMES:
        if key in row:
            row[key] = float(np.median([r[key] for r in rounds]))
    row["peak_rss_mb"] = max(r["peak_rss_mb"] for r in rounds)
    row["rss_rise_mb"] = max(r["rss_rise_mb"] for r in rounds)
    if "keras_over_torch" in row:
        row["ratios"] = " ".join(f"{r['keras_over_torch']:.2f}" for r in rounds)
    return row


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def time_windowing(recs, windows=(3, 15, 25), batch: int = 512, seed: int = 0) -> list[dict]:
    rows = []
    mats = [X for X, _ in recs]
    n = sum(len(X) for X in mats)
    F = mats[0].shape[1]
    for w in windows:
        loop_s = _timed(lambda: [loop_windows(X, w) for X in mats])
        view_s = min(_timed(lambda: [end_aligned_windows(X, w) for X in mats]) for _ in range(3))

        def epoch_of_batches():
            index = WindowIndex(mats, w)
            order = np.random.default_rng(seed).permutation(len(index))
            for start in range(0, len(index), batch):
                index[order[start : start + batch]]

        index_s = min(_timed(epoch_of_batches) for _ in range(3))
        rows.append(
            {
                "window": w,
                "frames": n,
                "loop_s": loop_s,
                "view_s": view_s,
                "index_epoch_s": index_s,
                "speedup_view": loop_s / view_s,
                "speedup_index": loop_s / index_s,
                "loop_mb": n * w * F * 4 / 2**20,
                "view_mb": (n + len(mats) * (w - 1)) * F * 4 / 2**20,
            }
        )
    return rows


def keras_or_reason():
    """(the keras module, "") when Keras 3 is importable, else (None, why the comparison is skipped)."""
    if importlib.util.find_spec("keras") is None:
        return None, "keras is not importable in this environment (not installed); Keras comparison skipped"
    os.environ.setdefault("KERAS_BACKEND", "torch")
    try:
        import keras
    except Exception as e:  # a broken backend install should not sink the torch benchmark
        return None, f"import keras failed ({type(e).__name__}: {e}); Keras comparison skipped"
    if not keras.__version__.startswith("3"):
        return None, f"keras {keras.__version__} is not Keras 3; comparison skipped"
    return keras, f"keras {keras.__version__}, backend {keras.backend.backend()}"


def _keras_net(keras, name: str, F: int, n_classes: int, groups: dict[str, slice], hp: dict):
    """The thesis net in plain Keras, as nets.py builds it in torch (Keras' default initialisers are
    the ones nets.py copies). The 3S-LSTM takes one input per feature group (its streams' slices)."""
    L = keras.layers
    if name == "fnn":
        return keras.Sequential(
            [
                keras.Input((F,)),
                L.Dense(F, activation="relu"),
                L.Dense(max(1, F // 2), activation="relu"),
                L.Dense(n_classes, activation="softmax"),
            ]
        )
    w = hp["window"]
    if name == "lstm1s":
        return keras.Sequential(
            [
                keras.Input((w, F)),
                L.LSTM(F, activation="tanh"),
                L.Dropout(hp["dropout"]),
                L.Dense(n_classes, activation="softmax"),
            ]
        )
    inputs = [keras.Input((w, s.stop - s.start)) for s in groups.values()]
    streams = [
        L.Dense(n_classes, activation="softmax")(L.Dropout(hp["dropout"])(L.LSTM(x.shape[-1])(x))) for x in inputs
    ]
    return keras.Model(inputs, L.Dense(n_classes, activation="softmax")(L.Add()(streams)))


def _keras_fit(keras, name: str, F: int, n_classes: int, groups, hp: dict, data, epochs: int, seed: int):
    """(seconds, CPU seconds of fit, seconds per epoch as EpochClock times ours, validation probabilities
    with the best-on-val_loss weights) for one net.

    `data` = (x, y, x_val, y_val). Like our trainer: a validation pass every epoch, the best epoch
    on val_loss restored at the end (EarlyStopping never stops: patience > epochs)."""
    keras.utils.set_random_seed(seed)
    x, y, xv, yv = data
    if hp["decay_steps"] is not None and hp["decay_rate"] is not None:
        lr = keras.optimizers.schedules.ExponentialDecay(hp["lr"], hp["decay_steps"], hp["decay_rate"])
    else:
        lr = hp["lr"]
    net = _keras_net(keras, name, F, n_classes, groups, hp)
    net.compile(optimizer=keras.optimizers.Adam(lr), loss="sparse_categorical_crossentropy", metrics=["accuracy"])
    best = keras.callbacks.EarlyStopping(monitor="val_loss", patience=epochs + 1, restore_best_weights=True)
    clock = EpochClock()  # Keras counts epochs from 0, our trainer from 1
    ends = keras.callbacks.LambdaCallback(on_epoch_end=lambda epoch, logs: clock.end(epoch + 1))
    t0, c0 = time.perf_counter(), time.process_time()
    net.fit(
        x,
        y,
        batch_size=hp["batch_size"],
        epochs=epochs,
        shuffle=True,
        validation_data=(xv, yv),
        verbose=0,
        callbacks=[best, ends],
    )
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    probs = net.predict(xv, batch_size=4096, verbose=0)
    keras.backend.clear_session()  # Keras' global state would otherwise grow round by round (peak RSS)
    return seconds, cpu, clock.seconds() if clock.intervals else None, probs


def time_keras(keras, name: str, train, val, groups: dict[str, slice], n_classes: int, epochs: int, seed: int) -> dict:
    """Keras s/epoch and val acc of one thesis model on the same standardised data, windows and labels.

    Window models train on the end-aligned windows labelled by `label_rule` and are validated on each
    val frame's own window and label, as our trainer; the TS-LSTM's members are fitted one after another
    (time = their sum) and their probabilities averaged. Each net gets a one-recording warm-up fit first,
    as `timed_fit` gives the torch side."""
    hp = training_defaults(name)
    mean, std = fit_standardisation(np.concatenate([X for X, _ in train]))
    ztr = [standardise(X, mean, std) for X, _ in train]
    zva = [standardise(X, mean, std) for X, _ in val]
    ytr, yva = [y for _, y in train], np.concatenate([y for _, y in val])
    F = ztr[0].shape[1]
    members = [{**hp, "window": w} for w in hp["windows"]] if name == "tslstm" else [hp]
    kind = "lstm1s" if name == "tslstm" else name

    def arrays(m: dict, rec: slice):
        if kind == "fnn":
            return np.concatenate(ztr[rec]), np.concatenate(ytr[rec]), np.concatenate(zva), yva
        itr, iva = WindowIndex(ztr[rec], m["window"], m["align"]), WindowIndex(zva, m["window"], m["align"])
        x, xv = itr[np.arange(len(itr))], iva[np.arange(len(iva))]
        if kind == "lstm3s":
            x, xv = [x[..., s] for s in groups.values()], [xv[..., s] for s in groups.values()]
        return x, itr.labels(ytr[rec], n_classes, m["label_rule"]), xv, yva

    seconds, cpu, per_epoch, probs = 0.0, 0.0, 0.0, []
    for m in members:
        _keras_fit(keras, kind, F, n_classes, groups, m, arrays(m, slice(0, 1)), 1, seed)  # warm-up
        s, c, e, p = _keras_fit(keras, kind, F, n_classes, groups, m, arrays(m, slice(None)), epochs, seed)
        seconds, cpu, per_epoch = seconds + s, cpu + c, per_epoch + e
        probs.append(p)
    acc = float((np.mean(probs, axis=0).argmax(axis=1) == yva).mean())
    return {
        "keras_s_per_epoch": per_epoch,
        "keras_fit_s_per_epoch": seconds / epochs,
        "keras_cpu_s_per_epoch": cpu / epochs,
        "keras_val_acc": acc,
    }


# ----------------------------------------------------------------------------- report


def table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """Fixed-width text table; columns are (key, header, format)."""
    cells = [[h for _, h, _ in columns]] + [[format(r[k], f) if k in r else "-" for k, _, f in columns] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    lines = ["  ".join(c.rjust(wd) for c, wd in zip(row, widths)) for row in cells]
    lines.insert(1, "  ".join("-" * wd for wd in widths))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=19900, help="total frames (ECH: 19,894)")
    ap.add_argument("--recordings", type=int, default=20, help="recordings of generated data (ECH: 20)")
    ap.add_argument("--epochs", type=int, default=5, help="training epochs per model (thesis: 300)")
    ap.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="torch-then-Keras rounds per model; times and ratios are the rounds' medians",
    )
    ap.add_argument(
        "--models", default=",".join(THESIS_MODELS), help="comma-separated subset of " + ",".join(THESIS_MODELS)
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="also write the results as JSON (atomically) to this file")
    args = ap.parse_args(argv)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    bad = [m for m in models if m not in THESIS_MODELS]
    if bad or args.frames < 100 or args.epochs < 2 or args.recordings < 4 or args.rounds < 1:
        ap.error(
            f"unknown models {bad}"
            if bad
            else "need --frames >= 100, --epochs >= 2 (an epoch's time is the "
            "interval between two epoch ends), --recordings >= 4, --rounds >= 1"
        )

    torch.set_num_threads(min(2, os.cpu_count() or 1))
    data = simulated_ech(args.frames, args.seed) or generated_ech(args.frames, args.recordings, args.seed)
    recs, groups, n_classes, source = data
    missing = [g for g in FEATURE_SETS["all"] if g not in groups]
    if missing:
        raise SystemExit(f"benchmark data lacks feature groups {missing}")
    n_val = 2
    test, val, train = recs[:1], recs[1 : 1 + n_val], recs[1 + n_val :]
    n_feat = sum(len(c) for c in groups.values())
    print(
        f"data: {source}; {len(recs)} recordings, {sum(len(y) for _, y in recs)} frames, {n_feat} features, "
        f"{n_classes} classes; train {sum(len(y) for _, y in train)} / val {sum(len(y) for _, y in val)} / "
        f"test {len(test[0][1])} frames"
    )
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} cores, "
        f"{args.epochs} epochs per model\n"
    )

    kernel = lstm_kernel.load()
    print(
        "LSTM training: "
        + (
            "the fused kernel (models/lstm_kernel.py); nn.LSTM s/epoch = the same fit through "
            "nn.LSTM, run just before it"
            if kernel is None
            else f"nn.LSTM ({kernel})"
        )
        + "\n"
    )
    keras, keras_note = keras_or_reason()
    print(f"load average before: {_load()}", file=sys.stderr)
    model_rows = []
    for name in models:
        t0 = time.perf_counter()
        rounds = []
        for _ in range(args.rounds):  # torch then Keras per round: the two see the same machine load
            row = time_model(name, train, val, test, groups, n_classes, args.epochs, args.seed)
            if keras is not None:
                row.update(time_keras(keras, name, train, val, group_slices(groups), n_classes, args.epochs, args.seed))
                row["keras_over_torch"] = row["keras_s_per_epoch"] / row["s_per_epoch"]
                row["fit_keras_over_torch"] = row["keras_fit_s_per_epoch"] / row["fit_s_per_epoch"]
                row["cpu_keras_over_torch"] = row["keras_cpu_s_per_epoch"] / row["cpu_s_per_epoch"]
            rounds.append(row)
        row = median_of_rounds(rounds)
        if keras is not None:
            row["target"] = "met" if row["keras_over_torch"] >= TARGET_RATIO else "MISSED"
        model_rows.append(row)
        print(f"  {name}: done in {time.perf_counter() - t0:.1f} s, load average {_load()}", file=sys.stderr)
    print(
        f"Models (thesis ECH hyper-parameters, {args.epochs} epochs, medians of {args.rounds} torch-then-Keras "
        f"rounds; val acc with the kept weights, best on "
        f"val_loss; memory = process RSS via psutil, sampled every 5 ms)"
    )
    print(
        table(
            model_rows,
            [
                ("model", "model", "s"),
                ("batch", "batch", "d"),
                ("window", "window", "s"),
                ("params", "params", ",d"),
                ("s_per_epoch", "s/epoch", ".3f"),
                ("nn_lstm_s_per_epoch", "nn.LSTM s/epoch", ".3f"),
                ("kernel_speedup", "kernel speed-up", ".2f"),
                ("infer_ms_per_frame", "offline ms/frame", ".4f"),
                ("online_ms_per_frame", "online ms/frame", ".3f"),
                ("peak_rss_mb", "peak RSS MB", ".0f"),
                ("rss_rise_mb", "RSS rise MB", ".1f"),
                ("val_acc", "val acc", ".3f"),
                ("keras_s_per_epoch", "keras s/epoch", ".3f"),
                ("keras_val_acc", "keras val acc", ".3f"),
                ("keras_over_torch", "keras/torch", ".2f"),
                ("ratios", "per round", "s"),
                ("target", f">={TARGET_RATIO:g}x", "s"),
                ("cpu_s_per_epoch", "cpu s/epoch", ".3f"),
                ("keras_cpu_s_per_epoch", "keras cpu s/epoch", ".3f"),
                ("cpu_keras_over_torch", "keras/torch cpu", ".2f"),
                ("fit_s_per_epoch", "fit s/epoch", ".3f"),
                ("keras_fit_s_per_epoch", "keras fit s/epoch", ".3f"),
                ("fit_keras_over_torch", "keras/torch fit", ".2f"),
            ],
        )
    )
    print(
        "s/epoch is wall time between epoch ends, the same on both sides (what the target is about); fit s/epoch\n"
        "is a whole fit's wall time / epochs, its one-off set-up included; cpu s/epoch is this process's CPU time\n"
        "per epoch of the whole fit, steadier on a loaded machine but it counts the two threads' spin-waiting too"
    )
    print(f"Keras: {keras_note}; load average after: {_load()}\n")

    win_rows = time_windowing(train + val + test, seed=args.seed)
    print(
        "Windowing all recordings: Algorithm 1 loop (copies) vs strided view vs WindowIndex "
        "(build + gather one epoch of shuffled 512-window batches)"
    )
    print(
        table(
            win_rows,
            [
                ("window", "w", "d"),
                ("frames", "frames", ",d"),
                ("loop_s", "loop s", ".3f"),
                ("view_s", "view s", ".5f"),
                ("index_epoch_s", "index epoch s", ".4f"),
                ("speedup_view", "view speed-up", ",.0f"),
                ("speedup_index", "index speed-up", ",.1f"),
                ("loop_mb", "loop MB", ".1f"),
                ("view_mb", "view MB", ".1f"),
            ],
        )
    )

    if args.json:
        payload = {
            "source": source,
            "epochs": args.epochs,
            "threads": torch.get_num_threads(),
            "models": model_rows,
            "keras": keras_note,
            "windowing": win_rows,
        }
        write_text_atomic(args.json, json.dumps(payload, indent=2))
    missed = [r["model"] for r in model_rows if r.get("target") == "MISSED"]
    if missed:  # README: a benchmark exits non-zero when it misses its target
        print(f"target missed (Keras/torch s/epoch < {TARGET_RATIO:g}): {missed}")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
