"""What the rest of the package needs to know about one model: a `ModelSpec`.

A model's module (e.g. `models/nets.py`, `models/mstcn.py`) defines its net(s) and its spec;
`models/registry.py` lists the specs, and training, hparams, reports, grids, the CLI and
streaming read them from there. This module imports nothing of har_utils, so any model module
can import it without a cycle.

Fields
* name / display: the key used everywhere (`--model`, params/models/<name>.yaml, MLflow) and the
  name in reports ("1S-LSTM").
* kind: how training feeds the net(s) and what the predictor does with them
  - "frame":    one net on single frames (window None);
  - "window":   one net on end-aligned windows of `hp["window"]` frames;
  - "ensemble": one net per window in `hp["windows"]`, trained one after another, probabilities
                averaged (histories prefixed by the member's window);
  - "sequence": one net on whole recordings, trained and predicted like the MS-TCN
                (`forward(x, mask)` -> list of stage logits, `models.mstcn.SequenceBatches` and
                `SequencePredictor`).
* builder(n_features, n_classes, groups, hp): the net, or for an ensemble one net per window.
* keys: the hyper-parameters this model reads beyond COMMON_KEYS (which every model reads).
  Their defaults live in params/models/<name>.yaml (and params/models/common.yaml).
* checks: {key: (predicate, "what it must be")} for keys of this model that the common checks
  (`models.train`) do not know.
* min_groups: feature groups the model needs at least (the 3S-LSTM runs one stream per group).
* nets: the net classes the builder makes; streaming finds a logged net's spec by its class.
* streaming: how `live.streaming` steps the net frame by frame (STREAMING), or None with
  `stream_note` saying why it cannot be streamed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

KINDS = ("frame", "window", "ensemble", "sequence")

# Read by the shared training loop for every model (models.train._train_member).
COMMON_KEYS = (
    "seed",
    "epochs",
    "lr",
    "decay_steps",
    "decay_rate",
    "monitor",
    "patience",
    "threads",
    "shuffle",
    "balance",  # frame and window models: draw the epoch's items class-balanced (sequence models refuse it)
    "members",  # frame, window and ensemble models: that many copies of the net(s), their probabilities averaged
    "augment",  # training-time augmentation (models.augment), never seen by a predictor
    "preprocess",
)

STREAMING = {
    "frame": "the net on the current frame alone (frame models)",
    "lstm": "an LSTM1S stepped with w staggered states (exact), or one carried state (approximate)",
    "lstm_streams": "an LSTM3S: one stepped LSTM1S per feature-group stream",
    "ring": "a ring buffer of the last w frames and the net run on it every frame (exact, O(w))",
    "self": "the predictor streams itself (its stream() method, e.g. the causal MS-TCN's CausalStream)",
}


def count(n: int) -> str:
    """'two' for 2: messages read like the thesis's prose (and like the grid reports before the registry)."""
    words = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")
    return words[n] if 0 <= n < len(words) else str(n)


@dataclass(frozen=True)
class ModelSpec:
    name: str
    display: str
    kind: str
    builder: Callable[..., Any]
    keys: tuple[str, ...] = ()
    nets: tuple[type, ...] = ()
    streaming: str | None = None
    stream_note: str = ""
    min_groups: int = 1
    checks: dict[str, tuple[Callable[[Any], bool], str]] = field(default_factory=dict)

    def __post_init__(self):
        where = f"model spec {self.name!r}"
        if not self.name or not self.name.isidentifier() or self.name != self.name.lower():
            raise ValueError(f"{where}: the name must be a lower-case identifier (it names params/models/<name>.yaml)")
        if self.kind not in KINDS:
            raise ValueError(f"{where}: kind {self.kind!r} is not one of {list(KINDS)}")
        if not callable(self.builder):
            raise ValueError(f"{where}: builder must be callable (n_features, n_classes, groups, hp) -> net(s)")
        if self.streaming is not None and self.streaming not in STREAMING:
            raise ValueError(f"{where}: streaming {self.streaming!r} is not one of {list(STREAMING)} or None")
        if self.streaming is None and not self.stream_note:
            raise ValueError(f"{where}: a model that cannot stream must say why (stream_note)")
        if (
            self.kind == "window"
            and "window" not in self.keys
            or self.kind == "ensemble"
            and "windows" not in self.keys
        ):
            raise ValueError(
                f"{where}: a {self.kind} model reads {'window' if self.kind == 'window' else 'windows'}; "
                "list it in keys"
            )
        if isinstance(self.min_groups, bool) or not isinstance(self.min_groups, int) or self.min_groups < 1:
            raise ValueError(f"{where}: min_groups must be an integer >= 1, got {self.min_groups!r}")
        clash = sorted(set(self.keys) & set(COMMON_KEYS))
        if clash:
            raise ValueError(f"{where}: keys {clash} are common to every model; list only the model's own")
        unknown = sorted(set(self.checks) - set(self.keys))
        if unknown:
            raise ValueError(f"{where}: checks for keys {unknown} the model does not list in keys")

    @property
    def all_keys(self) -> tuple[str, ...]:
        """Every hyper-parameter the model reads: the common ones, then its own."""
        return COMMON_KEYS + tuple(k for k in self.keys if k not in COMMON_KEYS)

    def needs_groups(self, n_groups: int, what: str = "the feature set") -> str | None:
        """Why a feature set (`what`) of n_groups groups cannot feed this model, or None when it can."""
        if n_groups >= self.min_groups:
            return None
        return f"{self.display} needs {count(self.min_groups)} feature groups; {what} has {count(n_groups)}"

    @property
    def sequence(self) -> bool:
        return self.kind == "sequence"
