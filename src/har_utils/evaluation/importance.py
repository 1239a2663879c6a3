"""Permutation feature importance with ELI5, and the thesis's importance heat map.

ELI5's permutation procedure (`eli5.permutation_importance.iter_shuffled`) shuffles one column (or one group of
columns) of the test frames at a time, ``n_iter`` times, and reports the drop in frame
accuracy (mean ± std). We run it three ways: per feature column, per joint (its x, y and
depth columns shuffled together) and per feature group. Shuffling is across all test
frames, so a feature's temporal pattern is destroyed as well as its values.

The heat map draws a representative frame (the last frame of the test recording with
most joints present): the skeleton from the recorded coordinates and a red circle on
every joint and work piece, its area proportional to the importance. Recordings without
video are drawn schematically; a work piece is placed where the operator's wrists were
when it first became visible.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from eli5.permutation_importance import iter_shuffled

from ..core.features import OBJECTS, group_of, joint_of
from ..core.skeleton import COCO18_JOINTS, COCO18_LIMBS


@dataclass
class ImportanceResult:
    run_id: str
    base_score: float
    per_feature: pd.DataFrame
    per_joint: pd.DataFrame
    per_group: pd.DataFrame
    report: dict = field(default_factory=dict)


def permutation_importance(predict_proba, recordings: list[tuple[np.ndarray, np.ndarray]],
                           columns_to_shuffle: list[list[int]], n_iter: int = 5,
                           seed: int = 0, on_step=None) -> tuple[float, np.ndarray, np.ndarray]:
    """(base accuracy, mean drop, std drop) for each entry of `columns_to_shuffle`.

    `predict_proba(X)` maps one recording's (T, F) features to (T, C) probabilities;
    recordings are concatenated for shuffling and split again for prediction. `on_step()`, when
    given, is called after each shuffled unit is scored (n_iter x units calls: a progress bar).
    """
    X = np.concatenate([x for x, _ in recordings]).astype(np.float32)
    y = np.concatenate([t for _, t in recordings])
    bounds = np.cumsum([0] + [len(t) for _, t in recordings])

    def score(Xs, ys):
        pred = np.concatenate([predict_proba(Xs[a:b]).argmax(1) for a, b in zip(bounds[:-1], bounds[1:])])
        return float((pred == ys).mean())

    # get_score_importances' default (shuffling X[:, cols] in place) is a no-op when cols is a
    # list: fancy indexing copies. iter_shuffled with pre_shuffle=True assigns from a row-shuffled
    # copy instead, which works for single columns and groups alike (a group keeps its rows together).
    rng = np.random.RandomState(seed)
    base = score(X, y)
    def drop(Xs):
        value = base - score(Xs, y)
        if on_step is not None:
            on_step()
        return value

    d = np.array([[drop(Xs) for Xs in iter_shuffled(X, columns_to_shuffle, pre_shuffle=True, random_state=rng)]
                  for _ in range(n_iter)])  # (n_iter, n_units)
    return base, d.mean(axis=0), d.std(axis=0, ddof=1) if n_iter > 1 else np.zeros(d.shape[1])


def column_units(columns: list[str]) -> tuple[list[str], list[list[int]], list[str], list[list[int]], list[str],
                                               list[list[int]]]:
    """The three ways of grouping columns: per column, per joint/work piece, per feature group."""
    feats = [[i] for i in range(len(columns))]
    joints: dict[str, list[int]] = {}
    groups: dict[str, list[int]] = {}
    for i, c in enumerate(columns):
        key = f"obj:{c.split('.', 1)[1]}" if group_of(c) == OBJECTS else (joint_of(c) or c.split(".", 1)[1])
        joints.setdefault(key, []).append(i)
        groups.setdefault(group_of(c), []).append(i)
    return columns, feats, list(joints), list(joints.values()), list(groups), list(groups.values())


def importance_steps(columns: list[str], n_iter: int = 5) -> int:
    """How many times `compute_importance` calls `on_step` (the total of its progress bar)."""
    _, feats, _, jcols, _, gcols = column_units(columns)
    return n_iter * (len(feats) + len(jcols) + len(gcols))


def compute_importance(predict_proba, recordings, columns: list[str], n_iter: int = 5, seed: int = 0,
                       on_step=None):
    names, feats, jnames, jcols, gnames, gcols = column_units(columns)
    base, fm, fs = permutation_importance(predict_proba, recordings, feats, n_iter, seed, on_step)
    _, jm, js = permutation_importance(predict_proba, recordings, jcols, n_iter, seed, on_step)
    _, gm, gs = permutation_importance(predict_proba, recordings, gcols, n_iter, seed, on_step)

    def frame(keys, m, s, key):
        return (pd.DataFrame({key: keys, "importance": m, "std": s})
                .sort_values("importance", ascending=False, ignore_index=True))
    per_feature = frame(names, fm, fs, "feature")
    per_feature.insert(1, "group", per_feature["feature"].map(group_of))
    return base, per_feature, frame(jnames, jm, js, "joint"), frame(gnames, gm, gs, "group")


def representative_frame(table: pd.DataFrame) -> int:
    """Row index of the last frame (in the final tenth) with the most joints present."""
    xs = table[[f"pose2d.{j}.x" for j in COCO18_JOINTS]].to_numpy()
    present = (~np.isnan(xs)).sum(axis=1)
    start = int(len(table) * 0.9)
    tail = present[start:] if len(present) - start > 0 else present
    return (start if len(present) - start > 0 else 0) + int(len(tail) - 1 - np.argmax(tail[::-1]))


def piece_locations(table: pd.DataFrame, pieces: list[str], window: int = 40) -> dict[str, tuple[float, float]]:
    """Where the wrists were in the frames after each work piece first became visible."""
    wrists = np.stack([table[[f"pose2d.{w}.x", f"pose2d.{w}.y"]].to_numpy() for w in ("r_wrist", "l_wrist")])
    out = {}
    for p in pieces:
        seen = np.flatnonzero(table[f"{OBJECTS}.{p}"].to_numpy() > 0)
        if len(seen) == 0:
            continue
        pts = wrists[:, seen[0]:seen[0] + window].reshape(-1, 2)
        pts = pts[~np.isnan(pts).any(axis=1)]
        if len(pts):
            out[p] = (float(pts[:, 0].mean()), float(pts[:, 1].mean()))
    return out


def heatmap_figure(table: pd.DataFrame, per_joint: pd.DataFrame, image_size, title: str, background=None):
    """The thesis's importance heat map for one recording's representative frame.

    Circles are drawn in image coordinates with their AREA proportional to the importance;
    the largest has a radius of 12 % of the skeleton's height, so the picture reads the same
    whether the operator is near or far. Without a background image the view is cropped to the
    operator and the work pieces.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle
    row = table.iloc[representative_frame(table)]
    w, h = image_size or (1920, 1080)
    imp = dict(zip(per_joint["joint"], per_joint["importance"].clip(lower=0)))
    scale = max(imp.values()) if imp and max(imp.values()) > 0 else 1.0
    pos = {j: (row[f"pose2d.{j}.x"], row[f"pose2d.{j}.y"]) for j in COCO18_JOINTS}
    pts = np.array([p for p in pos.values() if not np.isnan(p).any()]).reshape(-1, 2)
    pieces = piece_locations(table, [k[4:] for k in imp if k.startswith("obj:")])
    height = float(np.ptp(pts[:, 1])) if len(pts) > 1 else 0.2 * h
    r_max = 0.12 * max(height, 1.0)

    if background is None and len(pts):
        every = np.vstack([pts] + [np.array(list(pieces.values()))] * bool(pieces))
        lo, hi = every.min(axis=0) - 2 * r_max, every.max(axis=0) + 2 * r_max
    else:
        lo, hi = np.array([0.0, 0.0]), np.array([w, h], dtype=float)
    span = hi - lo
    fig = Figure(figsize=(8, 8 * span[1] / max(span[0], 1)) if span[0] >= span[1] else (8 * span[0] / span[1] + 2, 8))
    ax = fig.add_subplot()
    if background is not None:
        ax.imshow(background, extent=(0, w, h, 0))
    else:
        ax.set_facecolor("#f2f2f2")
    for a, b in COCO18_LIMBS:
        (xa, ya), (xb, yb) = pos[a], pos[b]
        if not np.isnan([xa, ya, xb, yb]).any():
            ax.plot([xa, xb], [ya, yb], color="#1f4e79", lw=2, zorder=2)

    def ring(x, y, value, dashed=False):
        if value > 0:
            ax.add_patch(Circle((x, y), r_max * np.sqrt(value / scale), fill=False, edgecolor="red", lw=2,
                                ls="--" if dashed else "-", zorder=4))
    for j, (x, y) in pos.items():
        if not np.isnan([x, y]).any():
            ax.plot([x], [y], "o", ms=4, color="#1f4e79", zorder=3)
            ring(x, y, imp.get(j, 0))
    for p, (x, y) in pieces.items():
        ax.plot([x], [y], "s", ms=7, color="#7f7f7f", zorder=3)
        ax.annotate(p.replace("_", " "), (x, y), textcoords="offset points", xytext=(6, 4), fontsize=7)
        ring(x, y, imp.get(f"obj:{p}", 0), dashed=True)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(hi[1], lo[1])
    ax.set_aspect("equal")
    ax.set_title(title + "\n(circle area ∝ accuracy drop when shuffled; dashed = work piece)", fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    return fig
