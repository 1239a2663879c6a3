"""Splits by whole recording: the test recording never influences model selection.

A split spec is a short string:

- ``thesis``   1 test recording, ``n_val`` (2) validation recordings, the rest training —
               drawn at random from the seed, as the thesis drew its test recording.
- ``loro``     leave-one-recording-out cross-validation: every recording is the test set
               once; validation recordings are drawn from the others.
- ``operator`` leave-one-operator-out (needs operators in the manifest): all recordings of one
               operator are the test set; validation is drawn from the other operators' recordings.
- ``operator:N`` the same test sets, but validation is ALL recordings of N other operators (drawn
               from the seed): the epoch kept and the configuration chosen are then those that carry
               over to people the model was not trained on, as the test asks; recordings of the
               training people in validation reward fitting those people.
- ``kfold:K``  K folds of whole recordings (grouped by operator when K equals the number of operators).
- ``tas:N``    an imported dataset's own split N (``splits/{train,test}.splitN.bundle``);
               validation is drawn from its training recordings.

Validation recordings are always disjoint from test and training recordings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dataset import Dataset
from .errors import HarError


class SplitError(HarError, ValueError):
    """A split (thesis, loro, operator, kfold:K, tas:N) that is malformed or does not fit the dataset."""


@dataclass(frozen=True)
class Fold:
    name: str
    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]

    def as_params(self) -> dict[str, str]:
        return {
            "fold": self.name,
            "train_recordings": ",".join(self.train),
            "val_recordings": ",".join(self.val),
            "test_recordings": ",".join(self.test),
        }


def make_folds(dataset: Dataset, split: str = "thesis", seed: int = 0, n_val: int = 2) -> list[Fold]:
    ids = list(dataset.recording_ids)
    kind, _, arg = split.partition(":")
    rng = np.random.default_rng(seed)
    if kind == "thesis":
        _need(ids, 2 + n_val, split)
        order = [ids[i] for i in rng.permutation(len(ids))]
        test, val = order[:1], order[1 : 1 + n_val]
        folds = [_fold("thesis", ids, test, val)]
    elif kind == "loro":
        _need(ids, 2 + n_val, split)
        folds = []
        for rid in ids:
            rest = [r for r in ids if r != rid]
            val = [rest[i] for i in rng.choice(len(rest), size=n_val, replace=False)]
            folds.append(_fold(f"loro-{rid}", ids, [rid], val))
    elif kind == "operator":
        by_op = _by_operator(dataset)
        val_ops = _val_operators(arg, split)
        if len(by_op) < 2 + val_ops:
            raise SplitError(
                f"split {split!r} needs at least {2 + val_ops} operators in the manifest, found {sorted(by_op)}"
            )
        folds = []
        for op, test in by_op.items():
            if val_ops:  # whole people for validation, at least one left to train on
                others = [o for o in by_op if o != op]
                chosen = sorted(others[i] for i in rng.choice(len(others), size=val_ops, replace=False))
                val = [r for o in chosen for r in by_op[o]]
            else:
                rest = [r for r in ids if r not in test]
                _need(rest, 1 + n_val, f"{split} (operator {op!r} held out)")
                val = [rest[i] for i in rng.choice(len(rest), size=n_val, replace=False)]
            folds.append(_fold(f"operator-{op}", ids, test, val))
    elif kind == "kfold":
        k = _int_arg(arg, split)
        _need(ids, k, split)
        by_op = _by_operator(dataset)
        if len(by_op) == k:
            groups = list(by_op.values())
        else:
            perm = [ids[i] for i in rng.permutation(len(ids))]
            groups = [list(g) for g in np.array_split(np.array(perm, dtype=object), k)]
        folds = []
        for i, test in enumerate(groups):
            rest = [r for r in ids if r not in test]
            _need(rest, 1 + n_val, f"{split} fold {i}")
            val = [rest[j] for j in rng.choice(len(rest), size=n_val, replace=False)]
            folds.append(_fold(f"kfold{k}-{i}", ids, list(test), val))
    elif kind == "tas":
        n = _int_arg(arg, split)
        key = f"tas:{n}"
        if key not in dataset.manifest.splits:
            raise SplitError(
                f"split {split!r}: the dataset has no split {key!r} "
                f"(it has {sorted(dataset.manifest.splits) or 'none'})"
            )
        spec = dataset.manifest.splits[key]
        train_ids, test = list(spec.get("train", [])), list(spec.get("test", []))
        unknown = [r for r in train_ids + test if r not in ids]
        if unknown:
            raise SplitError(f"split {key!r} names recordings the dataset lacks: {unknown[:5]}")
        _need(train_ids, 1 + n_val, f"{split} training part")
        val = [train_ids[i] for i in rng.choice(len(train_ids), size=n_val, replace=False)]
        folds = [Fold(key, tuple(r for r in train_ids if r not in val), tuple(val), tuple(test))]
    else:
        raise SplitError(f"unknown split {split!r}; use thesis, loro, operator, kfold:K or tas:N")
    for f in folds:
        check_disjoint(f)
    return folds


def check_disjoint(fold: Fold) -> None:
    """Raise if any recording is in two parts of a fold (the leakage guard every run goes through)."""
    parts = {"train": set(fold.train), "val": set(fold.val), "test": set(fold.test)}
    for a, b in (("train", "val"), ("train", "test"), ("val", "test")):
        both = parts[a] & parts[b]
        if both:
            raise SplitError(f"fold {fold.name!r}: recordings {sorted(both)} are in both {a} and {b}")
    if not fold.train or not fold.test:
        raise SplitError(f"fold {fold.name!r} has an empty training or test set")


def _fold(name: str, ids: list[str], test: list[str], val: list[str]) -> Fold:
    train = tuple(r for r in ids if r not in test and r not in val)
    return Fold(name, train, tuple(val), tuple(test))


def _by_operator(dataset: Dataset) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for r in dataset.manifest.recordings:
        if r.operator:
            out.setdefault(r.operator, []).append(r.id)
    return out


def _need(ids: list[str], n: int, what: str) -> None:
    if len(ids) < n:
        raise SplitError(f"split {what!r} needs at least {n} recordings, the dataset has {len(ids)}")


def _val_operators(arg: str, split: str) -> int:
    """operator:N's N, the operators validation holds (0: none, validation is n_val recordings)."""
    if not arg:
        return 0
    if not arg.isdigit() or int(arg) < 1:
        raise SplitError(f"split {split!r}: after 'operator:' give the number of validation operators (>= 1)")
    return int(arg)


def _int_arg(arg: str, split: str) -> int:
    try:
        k = int(arg)
    except ValueError:
        raise SplitError(f"split {split!r}: expected a number after ':'") from None
    if k < 2 and not split.startswith("tas"):
        raise SplitError(f"split {split!r}: need at least 2 folds")
    return k
