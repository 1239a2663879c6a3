"""Validation loss and accuracy over whole recordings, shared by every model whatever makes its logits."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

Recording = tuple[np.ndarray, np.ndarray]  # (features (T, F), labels (T,)) of one recording


def frame_scores(logits_of, net: nn.Module, recs: Sequence[Recording]) -> dict:
    """{val_loss, val_acc} over all frames of `recs`, given `logits_of(Z (T, F) tensor) -> (T, C)`:
    the validation every model shares, whatever turns a recording into per-frame logits."""
    if not recs:
        return {"val_loss": math.nan, "val_acc": math.nan}
    net.eval()
    loss_sum, correct, total = 0.0, 0, 0
    with torch.inference_mode():  # no autograd bookkeeping at all, unlike no_grad
        for Z, y in recs:
            logits = logits_of(torch.from_numpy(np.ascontiguousarray(Z)))
            yt = torch.from_numpy(y)
            loss_sum += float(nn.functional.cross_entropy(logits, yt, reduction="sum"))
            correct += int((logits.argmax(dim=1) == yt).sum())
            total += len(y)
    return {"val_loss": loss_sum / total, "val_acc": correct / total}
