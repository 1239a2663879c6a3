"""Training the four thesis models and the MS-TCN on whole recordings, deterministically.

`build_classifier(name, n_classes, groups, hparams, seed)` returns a `Classifier`;
`Classifier.fit(train, val)` trains it on recordings given as (X (T, F) raw float32
features incl. NaN, y (T,) int64 class indices) and `Classifier.predictor` is the
self-contained `FramewisePredictor` to evaluate or log.

Schedule (Keras semantics, as in the thesis): Adam (eps 1e-7, Keras' default),
cross-entropy, learning rate lr * decay_rate ** (step / decay_steps) per optimiser
step (ExponentialDecay, not staircase; decay_steps or decay_rate None = constant).
The FNN trains on shuffled frames; the LSTMs on shuffled windows (`align`: end, or
center offline) labelled by `label_rule` (default "last": the frame the window is
scored on; the thesis used the window's majority label, `label_rule: majority`). Features are standardised
with the training frames' NaN-aware mean/std, NaN -> 0 (= the training mean).
Which nets a model builds and how they are fed comes from its `ModelSpec` (`models.registry`):
its kind (frame / window / ensemble / sequence), builder and hyper-parameter keys; its defaults
come from params/models/<name>.yaml (`models.hparams.training_defaults`).
The MS-TCN ("mstcn", `har_utils.models.mstcn`, kind "sequence"; not one of the thesis's four)
goes through the same loop and Adam with whole recordings as the shuffled items
(`batch_recordings` per optimiser step) and its multi-stage loss: its training `loss`
is that objective, its val_loss the last stage's frame cross-entropy. Its predictor
is a `tcn.SequencePredictor`.

Validation runs every epoch on the validation recordings exactly as inference does:
one prediction per frame from the window ending on it, scored against that frame's
own label. The weights of the best epoch on `monitor` are restored at the end
(Keras ModelCheckpoint(save_best_only) + EarlyStopping(restore_best_weights)); with
`patience` set, training stops after that many epochs without improvement.
Documented choice: with no validation recordings and a val_* monitor, training runs
all epochs and keeps the last weights (val_loss / val_acc are NaN in the history).

History: one dict per epoch, {epoch (1-based), loss, acc, val_loss, val_acc, lr};
loss/acc are running means over the epoch's training batches in train mode (as
Keras reports them). TS-LSTM members are trained one after another, each on its own
window; their epochs are returned in that order with keys prefixed by the member's
window ("w3/loss", "w3/val_acc", ..., plus the unprefixed "epoch"), so every member
logs its own curves to MLflow. `Classifier.member_histories` holds the same epochs
unprefixed per member, {"w3": [...], "w7": [...]} ({"": history} for one-net models),
the shape `figures.training_curves_figure` draws one colour per member from.

Seed ensembles (`members: N`, default 1; frame, window and ensemble models): N copies of the model's
net(s), each with its own initial weights (drawn one after another from `seed`) and its own shuffling
(the seed derived from (seed, member)), trained one after another like TS-LSTM members, their keys
prefixed m1/ .. mN/ (m1.w3/ for a TS-LSTM's); the predictor, the model file and `har live` average
all members' probabilities, as they do a TS-LSTM's. members: 1 is the single net, as before.

Augmentation (`augment`, models.augment; off by default): every epoch a fresh, seeded draw of each
training recording's transforms, on the raw features, standardised with the un-augmented training
statistics. Validation, the predictor and everything built from it (evaluation, the model file,
`har live`) never augment.

Divergence: every step's loss and gradients are checked before the optimiser applies them; a
non-finite one stops the fit with `TrainingDiverged`, naming the epoch and batch (no gradient is
clipped: neither Keras by default nor the thesis clips). `model_file` refuses to write non-finite
weights, so a diverged run never leaves a model behind.

Determinism: every fit re-initialises the nets from `seed` and draws dropout masks
and shuffling from seeds derived from (seed, member), so two fits with the same data,
seed and thread count give identical weights and history. `fit` sets torch's global
seed and thread count (process-wide settings in torch).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from tqdm import (
    tqdm,  # plain text bar: works in terminals and notebooks without ipywidgets
)

from ..core.errors import HarError
from ..core.features import group_slices
from ..core.windows import ALIGNS, LABEL_RULES, WindowIndex, lookahead
from . import lstm_kernel, registry
from .augment import Augmenter, AugmentError, check_config
from .hparams import HPARAM_RULES, HparamsError, training_defaults
from .mstcn import SequenceBatches, SequencePredictor
from .nets import (
    FramewisePredictor,
    check_groups,
    fit_standardisation,
    loss_and_grads,
    standardise,
    windowed_logits_chunked,
)
from .preprocess import Pipeline, PreprocessError, parse_steps
from .scoring import Recording, frame_scores
from .spec import count

MONITORS = {"val_loss": "min", "val_acc": "max", "loss": "min", "acc": "max"}


# Checks of the keys several models share, in the order they are checked; a model's own keys
# are checked by its spec's `checks`. Only keys the model reads are checked.
# The type and range rules are models.hparams.HPARAM_RULES (one table, also applied when hyper-parameters
# are loaded); here the keys whose allowed values training defines. A model's own keys are checked by its
# spec's `checks`. Only keys the model reads are checked.
CHECKS: dict[str, tuple[Callable[[object], bool], str]] = {
    **HPARAM_RULES,
    "label_rule": (lambda v: v in LABEL_RULES, f"one of {list(LABEL_RULES)}"),
    "align": (lambda v: v in ALIGNS, f"one of {list(ALIGNS)}"),
    "monitor": (lambda v: v in MONITORS, f"one of {list(MONITORS)}"),
    "windows": (
        lambda v: HPARAM_RULES["windows"][0](list(v) if isinstance(v, tuple) else v) and len(set(v)) == len(v),
        "a non-empty list of distinct integers >= 1",
    ),
}

EpochCallback = Callable[[int, dict], None]


@dataclass
class _Member:
    net: nn.Module
    window: int | None  # None: frame model (FNN) or whole-recording model (MS-TCN)
    sequence: bool = False  # True: trained and predicted on whole recordings (MS-TCN)
    copy: int = 0  # which of the `members` copies it belongs to


class Classifier:
    """A registered model, its hyper-parameters and (after `fit`) its weights."""

    def __init__(
        self,
        name: str,
        n_classes: int,
        groups: dict[str, slice],
        hparams: dict,
        seed: int,
        class_names: Sequence[str] | None = None,
        feature_names: Sequence[str] | None = None,
    ):
        self.name = name
        self.spec = registry.get(name)
        self.n_classes = int(n_classes)
        self.input_groups = dict(groups)
        self.n_inputs = check_groups(self.input_groups)
        self.hparams, self.ignored_hparams = _resolve_hparams(name, hparams, seed)
        self.seed = int(seed)
        self.class_names = list(class_names) if class_names is not None else None
        self.input_names = list(feature_names) if feature_names is not None else None
        # the skeleton preprocessing (models.preprocess) turns the input columns into the net's columns
        self.preprocess = _pipeline(name, self.hparams, self.input_names, self.n_inputs)
        if self.preprocess is None:
            self.groups, self.feature_names = self.input_groups, self.input_names
        else:
            self.groups = group_slices(self.preprocess.groups)
            self.feature_names = list(self.preprocess.output_columns)
            self.n_inputs = self.preprocess.n_inputs  # the time column, when a step needs it, is fed too
        self.n_features = check_groups(self.groups)
        if self.spec.needs_groups(len(self.groups)):
            raise HparamsError(
                f"{name}: needs at least {count(self.spec.min_groups)} feature groups, got {list(self.groups)}"
            )
        if self.class_names is not None and len(self.class_names) != self.n_classes:
            raise HparamsError(f"{len(self.class_names)} class names for n_classes={self.n_classes}")
        self._members = self._build_members()
        self._mean: np.ndarray | None = None
        self._std: np.ndarray | None = None
        self.history: list[dict] = []
        self.member_histories: dict[str, list[dict]] = {}
        self.best_epochs: list[int | None] = []

    # ------------------------------------------------------------------ construction
    def _build_members(self) -> list[_Member]:
        torch.manual_seed(self.seed)
        return _build_members(self.name, self.n_features, self.n_classes, self.groups, self.hparams)

    @property
    def windows(self) -> list[int | None]:
        return [m.window for m in self._members]

    def n_parameters(self) -> int:
        return sum(p.numel() for m in self._members for p in m.net.parameters())

    # ------------------------------------------------------------------ training
    def fit(
        self,
        train: Sequence[Recording],
        val: Sequence[Recording],
        progress: bool = True,
        on_epoch: EpochCallback | None = None,
        desc: str | None = None,
        train_times: Sequence[np.ndarray] | None = None,
    ) -> list[dict]:
        """Train on whole recordings; returns the per-epoch history (see module docstring).

        `desc` labels the progress bar (default: the model's name), e.g. "fnn fold 3/5".
        `train_times`: each training recording's time stamps in seconds, which the `augment`
        transforms that work in time need (speed keeps them, pose_hold_hz requires them)."""
        hp = self.hparams
        train = _check_recordings(train, "train", self.n_inputs, self.n_classes)
        val = _check_recordings(val, "val", self.n_inputs, self.n_classes)
        if not train:
            raise HparamsError("no training recordings given")
        # augmentation moves, mirrors and drops the raw joints (what a camera sees), so it comes before
        # the preprocessing, which then runs on every fresh draw as the predictor runs it
        names = list(self.preprocess.input_columns) if self.preprocess is not None else self.feature_names
        augmenter = Augmenter(hp.get("augment"), names, self.class_names, self.n_classes)
        times = _check_times(train_times, train) if train_times is not None else None
        if augmenter.needs_time and times is None:
            raise AugmentError("augment.pose_hold_hz needs the training recordings' time stamps (train_times)")
        raw_train = train
        pipeline = self.preprocess
        if pipeline is not None:  # once per fit: the same pipeline the predictor applies
            train = [(pipeline.apply(X), y) for X, y in train]
            val = [(pipeline.apply(X), y) for X, y in val]
        _set_threads(hp["threads"])
        self._members = self._build_members()  # every fit starts from the seed's weights
        self._mean, self._std = fit_standardisation(np.concatenate([X for X, _ in train]))
        ztrain = [(standardise(X, self._mean, self._std), y) for X, y in train]
        resample = None
        if augmenter.active:
            mean, std = self._mean, self._std

            def resample(member_seed: int, epoch: int) -> list[Recording]:
                # training recordings only, raw features, a fresh draw per (member, epoch), standardised
                # with the un-augmented training statistics as inference standardises
                rng = np.random.default_rng(np.random.SeedSequence([member_seed, epoch]))
                out = []
                for i, (X, y) in enumerate(raw_train):
                    Xa, ya, _ = augmenter(X, y, None if times is None else times[i], rng)
                    if pipeline is not None:
                        Xa = pipeline.apply(Xa)
                    out.append((standardise(Xa, mean, std), ya))
                return out

        zval = [(standardise(X, self._mean, self._std), y) for X, y in val]
        self.history, self.member_histories, self.best_epochs = [], {}, []
        copies, windowed = self.hparams.get("members", 1) > 1, self.spec.kind == "ensemble"
        for k, member in enumerate(self._members):
            # each member's curves under its own prefix: w3/ (a TS-LSTM member), m2/ (a copy), m2.w3/ (both)
            parts = ([f"m{member.copy + 1}"] if copies else []) + ([f"w{member.window}"] if windowed else [])
            prefix = ".".join(parts) + "/" if parts else ""
            bar_desc = " ".join([desc or self.name] + [f"{p[0]}={p[1:]}" for p in parts])  # m2 -> m=2

            def log(epoch: int, entry: dict, prefix: str = prefix) -> None:
                row = {"epoch": epoch, **{prefix + key: v for key, v in entry.items() if key != "epoch"}}
                self.history.append(row)
                if on_epoch is not None:
                    on_epoch(epoch, row)

            hist, best = _train_member(
                member, ztrain, zval, hp, self.n_classes, _derive_seed(self.seed, k), progress, bar_desc, log, resample
            )
            self.member_histories[prefix.rstrip("/")] = hist
            self.best_epochs.append(best)
        return self.history

    # ------------------------------------------------------------------ inference
    @property
    def predictor(self) -> FramewisePredictor:
        """The per-frame model (eval mode), sharing this classifier's nets until the next fit.

        Available from the first epoch on (with the current weights, e.g. for an
        on_epoch callback); after fit it holds the kept (best or last) weights.
        """
        if self._mean is None:
            raise RuntimeError(f"{self.name}: call fit() before asking for the predictor")
        return _wrap(
            self._members,
            self._mean,
            self._std,
            self.class_names,
            self.feature_names,
            self.hparams.get("align", "end"),
            self.preprocess,
        )

    @property
    def input_columns(self) -> list[str] | None:
        """The raw columns `fit` and the predictor take, in order (with the preprocessing's time column)."""
        return list(self.preprocess.input_columns) if self.preprocess is not None else self.input_names

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(T, C) class probabilities of one recording's raw features (T, F)."""
        return self.predictor.predict_proba(X)

    def __repr__(self) -> str:
        return (
            f"Classifier({self.name!r}, classes={self.n_classes}, features={self.n_features}, "
            f"windows={self.windows}, fitted={self._mean is not None})"
        )


def build_classifier(
    name: str,
    n_classes: int,
    groups: dict[str, slice],
    hparams: dict,
    seed: int,
    class_names: Sequence[str] | None = None,
    feature_names: Sequence[str] | None = None,
) -> Classifier:
    """A `Classifier` for a registered model (`models.registry`); hparams override its defaults
    (params/models/<name>.yaml)."""
    registry.get(name)  # an unknown name is refused with the known ones
    return Classifier(name, n_classes, groups, hparams, seed, class_names, feature_names)


def resolve_hparams(name: str, hparams: dict, seed: int) -> dict:
    """The hyper-parameters a Classifier of this model would train with (defaults under `hparams`, checked)."""
    return _resolve_hparams(name, hparams, seed)[0]


def rebuild_predictor(
    name: str,
    n_classes: int,
    groups: dict[str, slice],
    hparams: dict,
    mean: np.ndarray,
    std: np.ndarray,
    class_names: Sequence[str] | None = None,
    feature_names: Sequence[str] | None = None,
    device: str = "cpu",
) -> FramewisePredictor:
    """The predictor a fitted `Classifier` of this model gives, with freshly built nets whose weights
    the caller loads (`models.model_file`). `hparams` are the RESOLVED ones (`Classifier.hparams`),
    used as they are: today's defaults must not change a saved model's architecture. With a
    ``preprocess`` in hparams, `groups` are the net's (the pipeline's output) and `feature_names`
    the raw input columns the pipeline is rebuilt over.
    device="meta" builds the nets without storage (shapes only): a model file's weights are checked
    against that before the real nets are allocated, which an edited file could make any size."""
    spec = registry.get(name)
    n_features = check_groups(dict(groups))
    preprocess = None
    if parse_steps(hparams.get("preprocess")):
        if feature_names is None:
            raise HparamsError(f"{name}: a model with preprocess {hparams['preprocess']} needs its input column names")
        preprocess = Pipeline(hparams["preprocess"], feature_names)
        if preprocess.n_outputs != n_features:
            raise HparamsError(
                f"{name}: preprocess {preprocess.steps} gives {preprocess.n_outputs} columns, the groups {n_features}"
            )
        feature_names = preprocess.output_columns
    if spec.needs_groups(len(groups)):
        raise HparamsError(f"{name}: needs at least {count(spec.min_groups)} feature groups, got {list(groups)}")
    missing = [k for k in spec.keys if k not in hparams and k != "align"]  # files from before align: "end"
    if missing:
        raise HparamsError(f"{name}: hyper-parameters {missing} are missing (the model reads {list(spec.keys)})")
    for key, (ok, what) in {**CHECKS, **spec.checks}.items():
        if key in hparams and key in spec.all_keys and not ok(hparams[key]):
            raise HparamsError(f"{name}: hyper-parameter {key}={hparams[key]!r} must be {what}")
    with torch.random.fork_rng(devices=[]), torch.device(device):  # initial weights are overwritten: RNG left alone
        members = _build_members(name, n_features, int(n_classes), dict(groups), dict(hparams))
    return _wrap(members, mean, std, class_names, feature_names, hparams.get("align", "end"), preprocess)


# ----------------------------------------------------------------------------- helpers


def _build_members(name: str, n_features: int, n_classes: int, groups: dict[str, slice], hp: dict) -> list[_Member]:
    """The model's net(s) from its spec's builder, with the window each is fed; `members` copies of
    them one after another (each copy drawing its own initial weights from torch's generator)."""
    spec = registry.get(name)
    out = []
    for copy in range(hp.get("members", 1)):
        built = spec.builder(n_features, n_classes, groups, hp)
        if spec.kind == "ensemble":
            nets, windows = list(built), hp["windows"]
            if len(nets) != len(windows):
                raise HparamsError(f"{name}: the builder made {len(nets)} nets for {len(windows)} windows")
        else:
            nets, windows = [built], [hp["window"] if spec.kind == "window" else None]
        for net in nets:
            if not isinstance(net, nn.Module):
                raise TypeError(f"{name}: the builder returned {type(net).__name__}, not a torch nn.Module")
        out += [_Member(net, w, sequence=spec.sequence, copy=copy) for net, w in zip(nets, windows)]
    return out


def _wrap(
    members: list[_Member],
    mean: np.ndarray,
    std: np.ndarray,
    class_names,
    feature_names,
    align: str = "end",
    preprocess: Pipeline | None = None,
) -> FramewisePredictor:
    """The per-frame predictor (eval mode) over this preprocessing, nets and standardisation."""
    if members[0].sequence:
        return SequencePredictor(
            members[0].net, mean, std, class_names=class_names, feature_names=feature_names, preprocess=preprocess
        ).eval()
    return FramewisePredictor(
        [m.net for m in members],
        [m.window for m in members],
        mean,
        std,
        class_names=class_names,
        feature_names=feature_names,
        align=align,
        preprocess=preprocess,
    ).eval()


def _pipeline(name: str, hparams: dict, columns: list[str] | None, n_inputs: int) -> Pipeline | None:
    steps = hparams.get("preprocess")
    try:
        if not parse_steps(steps):
            return None
        if columns is None or len(columns) != n_inputs:
            raise HparamsError(f"{name}: preprocess {steps} needs the names of the {n_inputs} input columns")
        return Pipeline(steps, columns)
    except PreprocessError as e:
        raise HparamsError(f"{name}: {e}") from e


def _resolve_hparams(name: str, hparams: dict, seed: int) -> tuple[dict, list[str]]:
    """The model's defaults under `hparams`, checked. Keys another registered model reads are
    accepted and reported as ignored, so one shared "common" block can feed every model; any
    other key is a typo and is refused."""
    spec = registry.get(name)
    hparams = dict(hparams or {})
    known = registry.all_keys()
    unknown = sorted(set(hparams) - known)
    if unknown:
        raise HparamsError(f"{name}: unknown hyper-parameters {unknown}; known: {sorted(known)}")
    if "seed" in hparams and hparams.pop("seed") != seed:
        raise HparamsError(f"{name}: hparams seed differs from the seed argument {seed}; pass one seed")
    ignored = sorted(set(hparams) - set(spec.all_keys))
    hp = {**training_defaults(name), **{k: v for k, v in hparams.items() if k not in ignored}}
    checks = {**CHECKS, **spec.checks}
    for key, (ok, what) in checks.items():
        if key in hp and not ok(hp[key]):
            raise HparamsError(f"{name}: hyper-parameter {key}={hp[key]!r} must be {what}")
    if "windows" in hp and "windows" in spec.all_keys:
        hp["windows"] = [int(w) for w in hp["windows"]]
    check_config(hp.get("augment"))
    if hp.get("members", 1) > 1 and spec.kind == "sequence":
        raise HparamsError(
            f"{name}: members={hp['members']}: a sequence model's predictor (and its live stream) runs one net; "
            "seed ensembles are built for frame, window and ensemble models"
        )
    if hp.get("balance") and spec.kind == "sequence":
        raise HparamsError(
            f"{name}: balance draws single frames or windows by class; a sequence model trains on whole "
            "recordings, whose frames it cannot draw apart"
        )
    if hp.get("align") == "center" and hp.get("label_rule") == "last" and spec.kind in ("window", "ensemble"):
        raise HparamsError(
            f"{name}: align=center scores each window on its middle frame, but label_rule=last "
            f"trains it on its end frame (a future frame); use label_rule middle (or majority)"
        )
    return hp, ignored


def _check_recordings(recs: Sequence[Recording], split: str, n_features: int, n_classes: int) -> list[Recording]:
    out = []
    for i, rec in enumerate(recs):
        where = f"{split} recording {i}"
        try:
            X, y = rec
        except (TypeError, ValueError):
            raise HparamsError(f"{where}: expected a pair (X, y), got {type(rec).__name__}") from None
        X = np.asarray(X, dtype=np.float32)
        y = np.asarray(y)
        if X.ndim != 2 or X.shape[1] != n_features or len(X) == 0:
            raise HparamsError(f"{where}: X has shape {X.shape}, expected (frames > 0, {n_features})")
        if y.shape != (len(X),):
            raise HparamsError(f"{where}: y has shape {y.shape}, expected ({len(X)},) like X")
        if not np.issubdtype(y.dtype, np.integer):
            raise HparamsError(f"{where}: y must hold integer class indices, got dtype {y.dtype}")
        bad = (y < 0) | (y >= n_classes)
        if bad.any():
            f = int(np.argmax(bad))
            raise HparamsError(f"{where}: label {int(y[f])} at frame {f} is outside [0, {n_classes})")
        inf = np.isinf(X)
        if inf.any():
            f, c = np.argwhere(inf)[0]
            raise HparamsError(f"{where}: feature column {c} is infinite at frame {f}")
        out.append((X, y.astype(np.int64)))
    return out


def _check_times(times: Sequence[np.ndarray], train: list[Recording]) -> list[np.ndarray]:
    if len(times) != len(train):
        raise HparamsError(f"{len(times)} time-stamp arrays for {len(train)} training recordings")
    out = []
    for i, (t, (X, _)) in enumerate(zip(times, train)):
        t = np.asarray(t, dtype=np.float64)
        if t.shape != (len(X),):
            raise HparamsError(f"train recording {i}: {t.shape} time stamps for {len(X)} frames")
        out.append(t)
    return out


# torch threads when `threads` is not set. These models' ops are small (one recording or a batch of
# windows at a time), so a second thread does not pay: on this project's idle 2-core machine
# (/tmp probe, FNN / 1S-LSTM 3 epochs on the COCO-18 CSV, MS-TCN 2 epochs on 20 Reach-to-Grasp
# recordings) 1 thread took 1.2 / 1.2 / 1.8 s and 2 threads 1.3 / 1.3 / 1.8 s with twice the CPU. With
# the other core busy (a nice 19 process), 2 threads took 45 s where 1 took 4.9 s for the FNN: a thread
# that must wait for a core stalls the other at every op. One thread is also the same arithmetic on
# every machine, so a seed gives the same weights whatever the core count.
DEFAULT_THREADS = 1


def _set_threads(threads: int | None) -> None:
    torch.set_num_threads(threads or DEFAULT_THREADS)
    try:
        torch.set_num_interop_threads(threads or DEFAULT_THREADS)
    except RuntimeError:
        pass  # only settable before the first inter-op parallel work in this process


def _derive_seed(seed: int, member: int) -> int:
    return int(np.random.SeedSequence([seed, member]).generate_state(1)[0])


class _WindowBatches:
    """The thesis models' training data: shuffled frames (FNN) or end-aligned windows (LSTMs).

    Same interface as `tcn.SequenceBatches`: `n_items` to shuffle, `batch_size` items per
    step, `batch(net, idx)` -> (loss, frames scored, frames right) with the loss's gradients added
    to the net's parameters, `evaluate(net, recs)`.

    The standardised frames are one torch tensor built once per member (the padded
    `WindowIndex.data` for windows), and `gather` copies a batch out of it with one
    `index_select`: no per-batch numpy fancy indexing and tensor wrapping. Windows are
    gathered time-major, (w, B, F) in memory, and handed to the net as the (B, w, F)
    transposed view: the LSTM kernel works time-major, so it reads them without a copy.
    """

    def __init__(self, window: int | None, train: list[Recording], hp: dict, n_classes: int):
        self.window = window
        self.lookahead = 0 if window is None else lookahead(window, hp["align"])
        if window is None:
            frames = np.concatenate([Z for Z, _ in train])
            labels = np.concatenate([y for _, y in train])
            self.rows = None
        else:
            index = WindowIndex([Z for Z, _ in train], window, hp["align"])
            frames = index.data
            labels = index.labels([y for _, y in train], n_classes, hp["label_rule"])
            # data row of step j of each window: its view row (first frame) + j
            self.rows = torch.from_numpy(index.rows)
            self.steps = torch.arange(window).unsqueeze(1)
        self.frames = torch.from_numpy(np.ascontiguousarray(frames, dtype=np.float32))
        self.labels = torch.from_numpy(labels)
        self.n_items = len(labels)
        self.batch_size = hp["batch_size"]

    def gather(self, idx: torch.Tensor) -> torch.Tensor:
        """The inputs of items idx: frames (B, F), or windows (B, w, F) laid out time-major."""
        if self.rows is None:
            return self.frames.index_select(0, idx)
        flat = (self.rows.index_select(0, idx).unsqueeze(0) + self.steps).reshape(-1)
        return self.frames.index_select(0, flat).view(self.window, len(idx), -1).transpose(0, 1)

    def batch(self, net: nn.Module, idx: np.ndarray) -> tuple[torch.Tensor, int, int]:
        idx = torch.from_numpy(idx)
        xb, yb = self.gather(idx), self.labels.index_select(0, idx)
        loss, hits = loss_and_grads(net, xb, yb)  # the nets' one training step (fused or autograd)
        return loss, len(idx), int(hits)

    def evaluate(self, net: nn.Module, recs: list[Recording]) -> dict:
        return _evaluate(net, self.window, recs, self.lookahead)


def epoch_order(data: SequenceBatches | _WindowBatches, hp: dict, generator: torch.Generator) -> np.ndarray:
    """The items of one epoch in the order they are trained: all of them shuffled (`shuffle`), or as
    many drawn with replacement, each with weight 1 / (its class's count) (`balance`: every class is
    drawn alike often, so a rare phase such as the reach weighs as much as rest), or in order."""
    n = data.n_items
    if hp.get("balance"):
        assert isinstance(data, _WindowBatches)  # sequence models refuse balance (_resolve_hparams)
        counts = torch.bincount(data.labels)
        weights = 1.0 / counts.to(torch.float64)[data.labels]
        return torch.multinomial(weights, n, replacement=True, generator=generator).numpy()
    return torch.randperm(n, generator=generator).numpy() if hp["shuffle"] else np.arange(n)


def _train_member(
    member: _Member,
    train: list[Recording],
    val: list[Recording],
    hp: dict,
    n_classes: int,
    seed: int,
    progress: bool,
    desc: str,
    log: Callable[[int, dict], None],
    resample: Callable[[int, int], list[Recording]] | None = None,
) -> tuple[list[dict], int | None]:
    """Train one net; returns its history and the 1-based epoch whose weights it kept (None = last).

    `resample(seed, epoch)`, when given, is the epoch's augmented training set (`augment`)."""
    net = member.net
    torch.manual_seed(seed)  # dropout masks
    shuffler = torch.Generator().manual_seed(seed)

    def batches(recs: list[Recording]) -> SequenceBatches | _WindowBatches:
        return SequenceBatches(recs, hp) if member.sequence else _WindowBatches(member.window, recs, hp, n_classes)

    data = batches(train)
    # fused: one kernel for all parameters instead of a Python loop over them; these nets are so
    # small that the optimiser's per-parameter overhead is a large share of a training step
    params = list(net.parameters())
    opt = torch.optim.Adam(params, lr=hp["lr"], eps=1e-7, fused=True)
    if hp["decay_steps"] is not None and hp["decay_rate"] is not None:
        rate, steps = float(hp["decay_rate"]), float(hp["decay_steps"])
        schedule = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: rate ** (step / steps))
    else:
        schedule = None
    monitor, mode = hp["monitor"], MONITORS[hp["monitor"]]
    can_monitor = bool(val) or not monitor.startswith("val_")
    best_value, best_epoch, best_state, stale = math.inf, None, None, 0
    history = []
    bar = tqdm(range(1, hp["epochs"] + 1), desc=desc, disable=not progress, leave=True)
    for epoch in bar:
        if resample is not None:
            data = batches(resample(seed, epoch))
        net.train()
        n = data.n_items
        order = epoch_order(data, hp, shuffler)
        loss_sum, correct, total = 0.0, 0, 0
        n_batches = -(-n // data.batch_size)
        for b, start in enumerate(range(0, n, data.batch_size), 1):
            for p in params:  # = opt.zero_grad(set_to_none=True), without its profiler-hook overhead
                p.grad = None  # (~13 us of a ~250 us 1S-LSTM step, measured on this machine)
            loss, frames, hits = data.batch(net, order[start : start + data.batch_size])  # forward + backward
            _check_finite_step(desc, epoch, b, n_batches, loss, params, net)  # before the step spoils the weights
            opt.step()
            if schedule is not None:
                schedule.step()
            loss_sum += float(loss) * frames
            correct += hits
            total += frames
        entry = {"epoch": epoch, "loss": loss_sum / total, "acc": correct / total}
        entry.update(data.evaluate(net, val))
        entry["lr"] = float(opt.param_groups[0]["lr"])
        history.append(entry)
        log(epoch, entry)
        bar.set_postfix(loss=f"{entry['loss']:.4f}", acc=f"{entry['acc']:.3f}", val_acc=f"{entry['val_acc']:.3f}")
        if can_monitor:
            value = entry[monitor] if mode == "min" else -entry[monitor]
            if value < best_value:
                best_value, best_epoch, stale = value, epoch, 0
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            else:
                stale += 1
                if hp["patience"] is not None and stale >= hp["patience"]:
                    break
    bar.close()
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()
    return history, best_epoch


class TrainingDiverged(HarError, ArithmeticError):
    """A training step's loss or gradient is not finite: the run stops before the weights are spoilt."""


def _check_finite_step(
    desc: str, epoch: int, batch: int, n_batches: int, loss: torch.Tensor, params: list[nn.Parameter], net: nn.Module
) -> None:
    """Stop at the first non-finite loss or gradient, naming where and what to try. No gradient is
    clipped (neither Keras nor the thesis clips): a non-finite step is an error, not a step to
    shrink. One reduction over the loss and all gradient norms and one sync per step (~20 us on these
    nets): the loss and the norms are >= 0, so their sum is finite exactly when every one of them is."""
    grads = [p.grad for p in params if p.grad is not None]
    if math.isfinite(float(torch.stack([loss.reshape(()), *torch._foreach_norm(grads)]).sum())):
        return
    names = {id(p): name for name, p in net.named_parameters()}
    bad = [names.get(id(p), "?") for p in params if p.grad is not None and not bool(torch.isfinite(p.grad).all())]
    what = f"the loss is {float(loss)}" + (f", the gradient of {', '.join(bad)} is not finite" if bad else "")
    raise TrainingDiverged(
        f"{desc}: training diverged in epoch {epoch}, batch {batch} of {n_batches}: {what}. The run stops "
        f"here and no model is written. Try a lower learning rate (--set lr=...), inputs with a smaller "
        f"range (the features are standardised with the training frames' mean and std; a rare joint or "
        f"an outlier can still give large values), or {lstm_kernel.ENV_SWITCH}=0 to compare with nn.LSTM"
    )


def _evaluate(net: nn.Module, window: int | None, recs: list[Recording], ahead: int = 0) -> dict:
    """Frame-level loss/accuracy: each frame predicted from the window scored on it (as inference)."""
    return frame_scores(lambda Z: windowed_logits_chunked(net, Z, window, lookahead=ahead), net, recs)
