"""The grid's executors measured: local pool vs Ray, Ray on a simulated multi-node cluster, and a
paper extrapolation of the thesis-profile ablation from measured per-cell times.

1. Throughput, same tiny grid (4 cells, SIMULATED tiny ECH, epochs=1, no model logged), each into a
   fresh SQLite store: the local pool (2 workers) vs a private local Ray (2 CPUs, 1 CPU per cell).
   Ray's start-up is reported apart from the grid's wall time.
2. Scaling: `ray.cluster_utils.Cluster` with 1, 2 and 4 nodes of 1 CPU each, all on this machine,
   running 8 cells that only sleep (this machine has 2 cores: sleeping cells show the spreading and
   the wall time falling with nodes; training cells would just share the same 2 cores).
3. Extrapolation on paper: seconds per epoch of each model on ECH-sized simulated data with one
   torch thread (a cell's share on a 1-CPU-per-cell cluster), times the thesis profile's epochs, plus
   the per-cell overhead measured in 1, scheduled longest-first onto nodes like this one (2 cells at
   a time): the full ablation 5 models x 4 feature sets (19 cells) x 2 tasks x 5 folds x 3 seeds.

    python benchmarks/bench_cluster.py [--skip-scaling] [--skip-extrapolation]
"""

from __future__ import annotations

import argparse
import heapq
import os
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _fresh_store(tmp: Path, name: str) -> None:
    os.environ.pop("MLFLOW_TRACKING_URI", None)
    os.environ["HAR_MLRUNS"] = str(tmp / f"mlruns-{name}")


def throughput(tmp: Path) -> dict:
    import ray

    from har_utils.experiments.grid import run_grid
    from har_utils.sim.simulator import write_synthetic_dataset

    ds = write_synthetic_dataset("ech", tmp / "tiny_ech", seed=1, runs_per_operator=3, scale=0.3)
    grid = tmp / "bench.yaml"
    grid.write_text(yaml.safe_dump({"name": "bench", "models": ["fnn", "lstm1s"], "features": ["2d", "3d"]}))
    out = {}
    kw = dict(grid=grid, profile="quick", overrides={"epochs": 1}, log_model=False, echo=lambda *_: None)
    _fresh_store(tmp, "warm")  # first-use costs (MLflow schema, imports) kept out of both timings
    run_grid(
        ds.path, executor="local", workers=2, experiment="warm", report_dir=tmp / "rw", **{**kw, "grid": _one(tmp)}
    )
    for name in ("local", "ray"):
        _fresh_store(tmp, name)
        startup = 0.0
        if name == "ray":
            t0 = time.perf_counter()
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
            startup = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = run_grid(
            ds.path,
            executor=name,
            workers=2,
            experiment=f"bench-{name}",
            report_dir=tmp / f"r-{name}",
            output_dir=tmp / f"nb-{name}",
            **kw,
        )
        wall = time.perf_counter() - t0
        if name == "ray":
            ray.shutdown()
        assert not res.failures, [o.error for o in res.failures]
        cells = len(res.outcomes)
        per_cell = sum(o.seconds for o in res.outcomes) / cells
        out[name] = {
            "cells": cells,
            "wall_s": wall,
            "cells_per_min": 60 * cells / wall,
            "startup_s": startup,
            "per_cell_s": per_cell,
        }
        print(
            f"  {name:<5}: {cells} cells in {wall:6.1f} s = {60 * cells / wall:5.2f} cells/min; mean cell "
            f"{per_cell:5.1f} s{f'; ray.init {startup:.1f} s (not in the wall time)' if startup else ''}",
            flush=True,
        )
    return out


def _one(tmp: Path) -> Path:
    p = tmp / "one.yaml"
    p.write_text(yaml.safe_dump({"name": "one", "models": ["fnn"], "features": ["2d"]}))
    return p


def _sleep_cell(seconds: float) -> str:
    import ray

    time.sleep(seconds)
    return ray.get_runtime_context().get_node_id()


def scaling(nodes_list=(1, 2, 4), cells: int = 8, sleep_s: float = 3.0) -> list[dict]:
    import ray
    from ray.cluster_utils import Cluster

    from har_utils.experiments.executors import RayExecutor

    rows = []
    for n in nodes_list:
        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
        for _ in range(n - 1):
            cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, log_to_driver=False)
        ex = RayExecutor(address=cluster.address)
        assert ex.nodes == n and ex.remote_workers
        list(ex.map(_sleep_cell, [0.1] * n, cpus=1))  # workers started on every node first
        t0 = time.perf_counter()
        used = [r for _, r in ex.map(_sleep_cell, [sleep_s] * cells, cpus=1)]
        wall = time.perf_counter() - t0
        ray.shutdown()
        cluster.shutdown()
        ideal = sleep_s * -(-cells // n)
        rows.append({"nodes": n, "wall_s": wall, "ideal_s": ideal, "nodes_used": len(set(used))})
        print(
            f"  {n} node(s) x 1 CPU: {cells} cells of {sleep_s:.0f} s sleep in {wall:5.1f} s "
            f"(ideal {ideal:.0f} s), spread over {len(set(used))} node(s)",
            flush=True,
        )
    return rows


def seconds_per_epoch(models) -> dict:
    import torch

    from bench_models import simulated_ech, timed_fit
    from har_utils.models.hparams import load_hparams

    torch.set_num_threads(1)
    recs, groups, n_classes, source = simulated_ech(19900, 0)
    val, train = recs[1:3], recs[3:]  # recs[0], the test recording, is not needed to time epochs
    print(
        f"  data: {source}; {sum(len(y) for _, y in recs)} frames, 1 torch thread, 1 timed epoch per model", flush=True
    )
    out = {}
    for m in models:
        hp = {**load_hparams("ech", m, "thesis", {}), "epochs": 1, "patience": None}  # the thesis's batch sizes
        _, fit_s, _cpu_s, _, _ = timed_fit(m, n_classes, groups, hp, 0, train, val)
        out[m] = fit_s
        print(f"  {m:<7} {fit_s:7.2f} s/epoch", flush=True)
    return out


def extrapolate(
    s_per_epoch: dict, overhead_s: float, node_list=(1, 4, 16), cells_per_node: int = 2, folds: int = 5, seeds: int = 3
) -> list[dict]:
    from har_utils.experiments.grid import load_grid
    from har_utils.models.hparams import load_hparams

    spec = load_grid("thesis")
    durations = []
    for task in ("ech", "ccd"):
        for feats in spec["features"]:
            for m in spec["models"]:
                if m == "lstm3s" and feats == "2d":
                    continue
                epochs = load_hparams(task, m, "thesis", {})["epochs"]
                durations += [overhead_s + epochs * s_per_epoch[m]] * (folds * seeds)
    total = sum(durations)
    rows = []
    for n in node_list:
        slots = [0.0] * (n * cells_per_node)  # longest first onto the slot that frees up first
        heapq.heapify(slots)
        for d in sorted(durations, reverse=True):
            heapq.heappush(slots, heapq.heappop(slots) + d)
        rows.append(
            {"nodes": n, "trainings": len(durations), "cpu_hours": total / 3600, "wall_hours": max(slots) / 3600}
        )
        print(
            f"  {n:>2} node(s) x {cells_per_node} cells: {len(durations)} trainings, {total / 3600:7.1f} "
            f"cell-hours -> wall {max(slots) / 3600:7.1f} h",
            flush=True,
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument("--skip-extrapolation", action="store_true")
    args = ap.parse_args(argv)
    print(
        f"load average at start: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} "
        f"({os.cpu_count()} cores)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        print("1. throughput on the same tiny grid (SIMULATED tiny ECH, epochs=1):", flush=True)
        tp = throughput(Path(tmp))
        print(f"  Ray / local throughput: {tp['ray']['cells_per_min'] / tp['local']['cells_per_min']:.2f}")
    if not args.skip_scaling:
        print("2. simulated multi-node Ray cluster on this machine, sleeping cells:", flush=True)
        scaling()
    if not args.skip_extrapolation:
        print("3. extrapolation of the thesis-profile ablation (per-epoch times measured here):", flush=True)
        spe = seconds_per_epoch(["fnn", "lstm1s", "lstm3s", "tslstm", "mstcn"])
        overhead = tp["local"]["per_cell_s"]  # a tiny cell at 1 epoch: kernel, data, MLflow, 1 short epoch
        print(f"  per-cell overhead (the tiny grid's mean cell): {overhead:.1f} s")
        extrapolate(spe, overhead)
    print(f"load average at end: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
