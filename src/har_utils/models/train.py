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
The MS-TCN ("mstcn", `har_utils.models.mstcn`; in ALL_MODELS, not in the thesis's MODEL_NAMES)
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

Determinism: every fit re-initialises the nets from `seed` and draws dropout masks
and shuffling from seeds derived from (seed, member), so two fits with the same data,
seed and thread count give identical weights and history. `fit` sets torch's global
seed and thread count (process-wide settings in torch).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn
from tqdm import (
    tqdm,  # plain text bar: works in terminals and notebooks without ipywidgets
)

from ..core.windows import ALIGNS, LABEL_RULES, WindowIndex, lookahead
from .mstcn import MSTCN, SequenceBatches, SequencePredictor
from .nets import (
    FNN,
    LSTM1S,
    LSTM3S,
    FramewisePredictor,
    check_groups,
    fit_standardisation,
    standardise,
    ts_lstm_members,
    windowed_logits_chunked,
)
from .scoring import Recording, frame_scores

MODEL_NAMES = ("fnn", "lstm1s", "lstm3s", "tslstm")       # the thesis's four (window/frame models)
SEQUENCE_MODELS = ("mstcn",)                              # beyond the thesis: whole-recording models
ALL_MODELS = MODEL_NAMES + SEQUENCE_MODELS
MONITORS = {"val_loss": "min", "val_acc": "max", "loss": "min", "acc": "max"}

# Thesis values for ECH (Tables 6.2-6.5); params/hparams/<task>.yaml overrides them.
DEFAULT_HPARAMS: dict[str, dict] = {
    "fnn": {"epochs": 300, "batch_size": 32, "lr": 1e-3, "decay_steps": None, "decay_rate": None},
    "lstm1s": {"epochs": 300, "batch_size": 512, "lr": 1e-3, "decay_steps": 100_000, "decay_rate": 0.9,
               "dropout": 0.15, "window": 3},
    "lstm3s": {"epochs": 300, "batch_size": 512, "lr": 1e-3, "decay_steps": 100_000, "decay_rate": 0.9,
               "dropout": 0.15, "window": 3},
    "tslstm": {"epochs": 300, "batch_size": 512, "lr": 1e-3, "decay_steps": 100_000, "decay_rate": 0.9,
               "dropout": 0.15, "windows": [3, 7, 12, 15]},
    # Not from the thesis: MS-TCN's paper values (Farha & Gall 2019), constant lr.
    "mstcn": {"epochs": 50, "lr": 5e-4, "decay_steps": None, "decay_rate": None, "stages": 4, "layers": 10,
              "channels": 64, "dropout": 0.5, "smooth_weight": 0.15, "smooth_tau": 4, "causal": False,
              "batch_recordings": 1},
}
COMMON_DEFAULTS = {"label_rule": "last", "patience": None, "monitor": "val_loss", "threads": None,
                   "shuffle": True}
# Window alignment and label rule (issue 10, kept apart from the model defaults above): end-aligned
# windows train on the label of the frame they are scored on ("last"); "majority" is the thesis's
# rule; align "center" scores a window on its middle frame (offline only, train with "middle").
COMMON_DEFAULTS["align"] = "end"
# Keys a model does not use (e.g. "window" for the FNN) are accepted and ignored, so one
# shared "common" block can feed every model; any other key is a typo and is refused.
_MSTCN_ONLY = {"stages", "layers", "channels", "smooth_weight", "smooth_tau", "causal", "batch_recordings"}
HPARAM_KEYS = frozenset({"epochs", "batch_size", "lr", "decay_steps", "decay_rate", "dropout", "window", "windows",
                         "label_rule", "align", "patience", "monitor", "threads", "shuffle", "seed"} | _MSTCN_ONLY)
_UNUSED_BY = {"fnn": {"dropout", "window", "windows", "label_rule", "align"}, "lstm1s": {"windows"},
              "lstm3s": {"windows"}, "tslstm": {"window"},
              "mstcn": {"batch_size", "window", "windows", "label_rule", "align"}}
for _name in ("fnn", "lstm1s", "lstm3s", "tslstm"):
    _UNUSED_BY[_name] |= _MSTCN_ONLY

EpochCallback = Callable[[int, dict], None]


@dataclass
class _Member:
    net: nn.Module
    window: int | None          # None: frame model (FNN) or whole-recording model (MS-TCN)
    sequence: bool = False      # True: trained and predicted on whole recordings (MS-TCN)


class Classifier:
    """One of ALL_MODELS, its hyper-parameters and (after `fit`) its weights."""

    def __init__(self, name: str, n_classes: int, groups: dict[str, slice], hparams: dict, seed: int,
                 class_names: Sequence[str] | None = None, feature_names: Sequence[str] | None = None):
        self.name = name
        self.n_classes = int(n_classes)
        self.groups = dict(groups)
        self.n_features = check_groups(self.groups)
        self.hparams, self.ignored_hparams = _resolve_hparams(name, hparams, seed)
        self.seed = int(seed)
        self.class_names = list(class_names) if class_names is not None else None
        self.feature_names = list(feature_names) if feature_names is not None else None
        if self.class_names is not None and len(self.class_names) != self.n_classes:
            raise ValueError(f"{len(self.class_names)} class names for n_classes={self.n_classes}")
        self._members = self._build_members()
        self._mean: np.ndarray | None = None
        self._std: np.ndarray | None = None
        self.history: list[dict] = []
        self.member_histories: dict[str, list[dict]] = {}
        self.best_epochs: list[int | None] = []

    # ------------------------------------------------------------------ construction
    def _build_members(self) -> list[_Member]:
        torch.manual_seed(self.seed)
        hp, F, C = self.hparams, self.n_features, self.n_classes
        if self.name == "fnn":
            return [_Member(FNN(F, C), None)]
        if self.name == "lstm1s":
            return [_Member(LSTM1S(F, C, hp["dropout"]), hp["window"])]
        if self.name == "lstm3s":
            return [_Member(LSTM3S(self.groups, C, hp["dropout"]), hp["window"])]
        if self.name == "mstcn":
            net = MSTCN(F, C, hp["stages"], hp["layers"], hp["channels"], hp["dropout"], hp["causal"])
            return [_Member(net, None, sequence=True)]
        nets = ts_lstm_members(F, C, hp["dropout"], hp["windows"])
        return [_Member(net, w) for net, w in zip(nets, hp["windows"])]

    @property
    def windows(self) -> list[int | None]:
        return [m.window for m in self._members]

    def n_parameters(self) -> int:
        return sum(p.numel() for m in self._members for p in m.net.parameters())

    # ------------------------------------------------------------------ training
    def fit(self, train: Sequence[Recording], val: Sequence[Recording], progress: bool = True,
            on_epoch: EpochCallback | None = None) -> list[dict]:
        """Train on whole recordings; returns the per-epoch history (see module docstring)."""
        hp = self.hparams
        train = _check_recordings(train, "train", self.n_features, self.n_classes)
        val = _check_recordings(val, "val", self.n_features, self.n_classes)
        if not train:
            raise ValueError("no training recordings given")
        _set_threads(hp["threads"])
        self._members = self._build_members()        # every fit starts from the seed's weights
        self._mean, self._std = fit_standardisation(np.concatenate([X for X, _ in train]))
        ztrain = [(standardise(X, self._mean, self._std), y) for X, y in train]
        zval = [(standardise(X, self._mean, self._std), y) for X, y in val]
        self.history, self.member_histories, self.best_epochs = [], {}, []
        prefixed = self.name == "tslstm"
        for k, member in enumerate(self._members):
            prefix = f"w{member.window}/" if prefixed else ""
            desc = f"{self.name} w={member.window}" if prefixed else self.name

            def log(epoch: int, entry: dict, prefix: str = prefix) -> None:
                row = {"epoch": epoch, **{prefix + key: v for key, v in entry.items() if key != "epoch"}}
                self.history.append(row)
                if on_epoch is not None:
                    on_epoch(epoch, row)

            hist, best = _train_member(member, ztrain, zval, hp, self.n_classes, _derive_seed(self.seed, k),
                                       progress, desc, log)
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
        if self._members[0].sequence:
            return SequencePredictor(self._members[0].net, self._mean, self._std, class_names=self.class_names,
                                     feature_names=self.feature_names).eval()
        p = FramewisePredictor([m.net for m in self._members], self.windows, self._mean, self._std,
                               class_names=self.class_names, feature_names=self.feature_names,
                               align=self.hparams.get("align", "end"))
        return p.eval()

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(T, C) class probabilities of one recording's raw features (T, F)."""
        return self.predictor.predict_proba(X)

    def __repr__(self) -> str:
        return (f"Classifier({self.name!r}, classes={self.n_classes}, features={self.n_features}, "
                f"windows={self.windows}, fitted={self._mean is not None})")


def build_classifier(name: str, n_classes: int, groups: dict[str, slice], hparams: dict, seed: int,
                     class_names: Sequence[str] | None = None,
                     feature_names: Sequence[str] | None = None) -> Classifier:
    """A `Classifier` for one of ALL_MODELS; hparams override DEFAULT_HPARAMS[name]."""
    if name not in ALL_MODELS:
        raise ValueError(f"unknown model {name!r}; choose one of {list(ALL_MODELS)}")
    return Classifier(name, n_classes, groups, hparams, seed, class_names, feature_names)


# ----------------------------------------------------------------------------- helpers

def _resolve_hparams(name: str, hparams: dict, seed: int) -> tuple[dict, list[str]]:
    hparams = dict(hparams or {})
    unknown = sorted(set(hparams) - HPARAM_KEYS)
    if unknown:
        raise ValueError(f"{name}: unknown hyper-parameters {unknown}; known: {sorted(HPARAM_KEYS)}")
    if "seed" in hparams and hparams.pop("seed") != seed:
        raise ValueError(f"{name}: hparams seed differs from the seed argument {seed}; pass one seed")
    ignored = sorted(set(hparams) & _UNUSED_BY[name])
    hp = {**COMMON_DEFAULTS, **DEFAULT_HPARAMS[name], **{k: v for k, v in hparams.items() if k not in ignored}}

    def need(key: str, ok: bool, what: str) -> None:
        if not ok:
            raise ValueError(f"{name}: hyper-parameter {key}={hp[key]!r} must be {what}")

    def is_int(v) -> bool:
        return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

    need("epochs", is_int(hp["epochs"]) and hp["epochs"] >= 1, "an integer >= 1")
    if name != "mstcn":
        need("batch_size", is_int(hp["batch_size"]) and hp["batch_size"] >= 1, "an integer >= 1")
    need("lr", isinstance(hp["lr"], (int, float)) and hp["lr"] > 0, "a number > 0")
    need("decay_steps", hp["decay_steps"] is None or (isinstance(hp["decay_steps"], (int, float))
                                                      and hp["decay_steps"] > 0), "None or > 0")
    need("decay_rate", hp["decay_rate"] is None or (isinstance(hp["decay_rate"], (int, float))
                                                    and hp["decay_rate"] > 0), "None or > 0")
    need("label_rule", hp["label_rule"] in LABEL_RULES, f"one of {list(LABEL_RULES)}")
    need("align", hp["align"] in ALIGNS, f"one of {list(ALIGNS)}")
    if hp["align"] == "center" and hp["label_rule"] == "last" and name in ("lstm1s", "lstm3s", "tslstm"):
        raise ValueError(f"{name}: align=center scores each window on its middle frame, but label_rule=last "
                         f"trains it on its end frame (a future frame); use label_rule middle (or majority)")
    need("monitor", hp["monitor"] in MONITORS, f"one of {list(MONITORS)}")
    need("patience", hp["patience"] is None or (is_int(hp["patience"]) and hp["patience"] >= 1), "None or >= 1")
    need("threads", hp["threads"] is None or (is_int(hp["threads"]) and hp["threads"] >= 1), "None or >= 1")
    need("shuffle", isinstance(hp["shuffle"], bool), "true or false")
    if name != "fnn":
        need("dropout", isinstance(hp["dropout"], (int, float)) and 0 <= hp["dropout"] < 1, "in [0, 1)")
    if name in ("lstm1s", "lstm3s"):
        need("window", is_int(hp["window"]) and hp["window"] >= 1, "an integer >= 1")
    if name == "tslstm":
        ws = hp["windows"]
        need("windows", isinstance(ws, (list, tuple)) and len(ws) >= 1 and all(is_int(w) and w >= 1 for w in ws)
             and len(set(ws)) == len(ws), "a non-empty list of distinct integers >= 1")
        hp["windows"] = [int(w) for w in ws]
    if name == "mstcn":
        for key in ("stages", "layers", "channels", "batch_recordings"):
            need(key, is_int(hp[key]) and hp[key] >= 1, "an integer >= 1")
        need("smooth_weight", isinstance(hp["smooth_weight"], (int, float)) and hp["smooth_weight"] >= 0, ">= 0")
        need("smooth_tau", isinstance(hp["smooth_tau"], (int, float)) and hp["smooth_tau"] > 0, "a number > 0")
        need("causal", isinstance(hp["causal"], bool), "true or false")
    return hp, ignored


def _check_recordings(recs: Sequence[Recording], split: str, n_features: int, n_classes: int) -> list[Recording]:
    out = []
    for i, rec in enumerate(recs):
        where = f"{split} recording {i}"
        try:
            X, y = rec
        except (TypeError, ValueError):
            raise ValueError(f"{where}: expected a pair (X, y), got {type(rec).__name__}") from None
        X = np.asarray(X, dtype=np.float32)
        y = np.asarray(y)
        if X.ndim != 2 or X.shape[1] != n_features or len(X) == 0:
            raise ValueError(f"{where}: X has shape {X.shape}, expected (frames > 0, {n_features})")
        if y.shape != (len(X),):
            raise ValueError(f"{where}: y has shape {y.shape}, expected ({len(X)},) like X")
        if not np.issubdtype(y.dtype, np.integer):
            raise ValueError(f"{where}: y must hold integer class indices, got dtype {y.dtype}")
        bad = (y < 0) | (y >= n_classes)
        if bad.any():
            f = int(np.argmax(bad))
            raise ValueError(f"{where}: label {int(y[f])} at frame {f} is outside [0, {n_classes})")
        inf = np.isinf(X)
        if inf.any():
            f, c = np.argwhere(inf)[0]
            raise ValueError(f"{where}: feature column {c} is infinite at frame {f}")
        out.append((X, y.astype(np.int64)))
    return out


def _set_threads(threads: int | None) -> None:
    torch.set_num_threads(threads or min(2, os.cpu_count() or 1))
    try:
        torch.set_num_interop_threads(threads or min(2, os.cpu_count() or 1))
    except RuntimeError:
        pass  # only settable before the first inter-op parallel work in this process


def _derive_seed(seed: int, member: int) -> int:
    return int(np.random.SeedSequence([seed, member]).generate_state(1)[0])


class _WindowBatches:
    """The thesis models' training data: shuffled frames (FNN) or end-aligned windows (LSTMs).

    Same interface as `tcn.SequenceBatches`: `n_items` to shuffle, `batch_size` items per
    step, `batch(net, idx)` -> (loss, frames scored, frames right), `evaluate(net, recs)`.
    """

    def __init__(self, window: int | None, train: list[Recording], hp: dict, n_classes: int):
        self.window = window
        self.lookahead = 0 if window is None else lookahead(window, hp["align"])
        if window is None:
            frames = np.concatenate([Z for Z, _ in train])
            labels = np.concatenate([y for _, y in train])
            self.gather = lambda idx: frames[idx]      # noqa: E731
        else:
            index = WindowIndex([Z for Z, _ in train], window, hp["align"])
            labels = index.labels([y for _, y in train], n_classes, hp["label_rule"])
            self.gather = index.__getitem__
        self.labels = torch.from_numpy(labels)
        self.n_items = len(labels)
        self.batch_size = hp["batch_size"]
        self.loss_fn = nn.CrossEntropyLoss()

    def batch(self, net: nn.Module, idx: np.ndarray) -> tuple[torch.Tensor, int, int]:
        xb, yb = torch.from_numpy(self.gather(idx)), self.labels[idx]
        logits = net(xb)
        return self.loss_fn(logits, yb), len(idx), int((logits.argmax(dim=1) == yb).sum())

    def evaluate(self, net: nn.Module, recs: list[Recording]) -> dict:
        return _evaluate(net, self.window, recs, self.lookahead)


def _train_member(member: _Member, train: list[Recording], val: list[Recording], hp: dict, n_classes: int,
                  seed: int, progress: bool, desc: str, log: Callable[[int, dict], None]
                  ) -> tuple[list[dict], int | None]:
    """Train one net; returns its history and the 1-based epoch whose weights it kept (None = last)."""
    net = member.net
    torch.manual_seed(seed)                            # dropout masks
    shuffler = torch.Generator().manual_seed(seed)
    data = SequenceBatches(train, hp) if member.sequence else _WindowBatches(member.window, train, hp, n_classes)
    # fused: one kernel for all parameters instead of a Python loop over them; these nets are so
    # small that the optimiser's per-parameter overhead is a large share of a training step
    opt = torch.optim.Adam(net.parameters(), lr=hp["lr"], eps=1e-7, fused=True)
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
        net.train()
        n = data.n_items
        order = torch.randperm(n, generator=shuffler).numpy() if hp["shuffle"] else np.arange(n)
        loss_sum, correct, total = 0.0, 0, 0
        for start in range(0, n, data.batch_size):
            loss, frames, hits = data.batch(net, order[start:start + data.batch_size])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if schedule is not None:
                schedule.step()
            loss_sum += float(loss.detach()) * frames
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


def _evaluate(net: nn.Module, window: int | None, recs: list[Recording], ahead: int = 0) -> dict:
    """Frame-level loss/accuracy: each frame predicted from the window scored on it (as inference)."""
    return frame_scores(lambda Z: windowed_logits_chunked(net, Z, window, lookahead=ahead), net, recs)
