"""Live cost per frame of the skeleton preprocessing on real movements (issue 21: 30 fps with it).

    python benchmarks/bench_preprocess_stream.py [--data /work/rtgdata/data/rtg_sized_opcal] [--frames 3000]

On ONE core, as `har live` runs: for each input below, frames of Reach-to-Grasp recordings fed one at a
time to `PipelineStream.step` (the preprocessing alone) and to `StreamingRecognizer.proba` (the
preprocessing, standardisation, the net and softmax: what live adds per frame after the pose), p50 and
p99 in ms. The inputs: the task file's (params/hparams/reach_to_grasp_sized.yaml) FNN and MS-TCN, and
the FNN's earlier input (`fnn_before_drop`, every centred position kept, no calibration). The task
file's inputs read the operator's calibration (`operator_scale`): the data is `har calibrate-operators`'s.
The nets are trained for one epoch on a few recordings (latency does not depend on the weights'
values). The inputs take turns every 100 frames so that load from other processes hits each alike; the
load average is printed beside the figures. A frame at 30 fps has 33.3 ms; the pose estimator's share
is bench_live.py's.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from ablation_preprocess import CONFIGS  # benchmarks/ is on sys.path when this file runs
from har_utils.core.dataset import read_dataset
from har_utils.core.features import group_slices
from har_utils.live.streaming import StreamingRecognizer
from har_utils.models.hparams import load_hparams, model_hparams
from har_utils.models.train import build_classifier

DATA = "/work/rtgdata/data/rtg_sized_opcal"
BEFORE_DROP = CONFIGS["trailing_geometry"][1]  # the FNN's default before round 3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=DATA)
    ap.add_argument("--frames", type=int, default=3000, help="frames timed per input and stage")
    a = ap.parse_args()
    torch.set_num_threads(1)
    ds = read_dataset(a.data)
    inputs = {
        "fnn": ("fnn", load_hparams(ds.task, "fnn")),
        "fnn_before_drop": ("fnn", {**load_hparams(ds.task, "fnn"), "preprocess": BEFORE_DROP}),
        "mstcn": ("mstcn", load_hparams(ds.task, "mstcn")),
    }
    ids = ds.recording_ids
    streams, recognisers, matrices = {}, {}, {}
    for name, (model, hp) in inputs.items():
        hp = {**model_hparams(hp), "epochs": 1, "threads": 1}
        groups = ds.feature_groups("2d_hands_opcal" if "operator_scale" in hp["preprocess"] else "2d_hands")
        raw = [c for cols in groups.values() for c in cols]
        clf = build_classifier(model, len(ds.classes), group_slices(groups), hp, 0, ds.classes, raw)
        cols = clf.input_columns or raw
        recs = [(ds.recordings[r].matrix(cols)[::4], ds.recordings[r].label_ids(ds.classes)[::4]) for r in ids[:6]]
        clf.fit(recs[:4], recs[4:], progress=False)
        pipeline = clf.preprocess  # the fitted predictor's own pipeline
        assert pipeline is not None
        streams[name] = pipeline.stream()
        recognisers[name] = StreamingRecognizer(clf.predictor)
        # every recording in turn, from frame 0 (the stream's state carries on as one long live run)
        matrices[name] = np.concatenate([ds.recordings[r].matrix(cols) for r in ids[:: max(1, len(ids) // 20)]])
        print(f"{name}: {len(hp['preprocess'])} steps, {pipeline.n_outputs} net inputs", flush=True)
    times: dict[tuple[str, str], list[float]] = {(n, s): [] for n in inputs for s in ("preprocess", "recognise")}
    pos = dict.fromkeys(inputs, 0)
    while min(len(v) for v in times.values()) < a.frames:
        for name in inputs:
            X = matrices[name]
            for stage in ("preprocess", "recognise"):
                f = streams[name].step if stage == "preprocess" else recognisers[name].proba
                for _ in range(100):
                    x = X[pos[name] % len(X)]
                    t0 = time.perf_counter()
                    f(x)
                    times[(name, stage)].append(1e3 * (time.perf_counter() - t0))
                    pos[name] += 1
    print(f"load average {os.getloadavg()[0]:.2f} (1 min), one torch thread")
    print("| input | stage | p50 ms | p99 ms | frames |")
    print("|---|---|---|---|---|")
    for (name, stage), ms in times.items():
        print(f"| {name} | {stage} | {np.percentile(ms, 50):.2f} | {np.percentile(ms, 99):.2f} | {len(ms)} |")


if __name__ == "__main__":
    main()
