"""`har`: the command line for batch use (the notebooks call the same functions).

    har synth {ech,ccd} OUT              simulate a thesis task (a simulator, not the thesis data)
    har import-tas SRC OUT               a temporal-action-segmentation dataset (MS-TCN layout)
    har export-tas DATASET OUT           ... and back
    har import-csv CSV OUT               the COCO-18 CSV layout (e.g. ../shared/data/coco18_csv)
    har import-openpose FOLDER OUT       a folder of OpenPose *_keypoints.json files
    har record SOURCE OUT                record RGB-D (synthetic:ech, webcam:0, realsense, kinect, ...)
    har recording-info REC [--validate]  what a recording holds
    har extract REC... --out DATASET     pose + depth per joint + objects -> a dataset
    har live --model URI --source SPEC   live recognition, predictions published on tcp://127.0.0.1
    har info DATASET                     what a dataset holds
    har train DATASET --model M --features F [--split S] [--profile P] [--params FILE] [--set k=v ...]
    har grid DATASET [--grid thesis]     the ablation grid through papermill (resumable; --executor ray)
    har server start|stop|status|env     the team tracking server (PostgreSQL + mlflow server, loopback)
    har broker start|stop|status         a local MQTT broker (mosquitto, loopback, password) for har live --publish
    har importance [--run-id R]          ELI5 permutation importance + heat map
    har demo                             the README's demo
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

from .capture.sources import SOURCES, SDKMissingError, SourceError
from .core.features import FEATURE_SETS
from .core.specs import SIZE
from .models import registry
from .models.hparams import check_overrides, parse_overrides
from .perception.objects import OBJECT_SOURCES
from .perception.pose_backends import POSE_BACKENDS


def _add_common_out(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="har", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="simulate labelled recordings of a thesis task (marked simulated)")
    p.add_argument("task", choices=["ech", "ccd"])
    p.add_argument("out", type=Path)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--operators", type=int, default=None, help="default 2 (plain), 5 (realistic)")
    p.add_argument("--variant", default="plain", choices=["plain", "realistic"],
                   help="realistic: skipped/repeated steps, re-handovers, confusable pieces, detector cross-talk, "
                        "recordings cut mid-task (plain follows the task order exactly: decoding's upper bound)")
    p.add_argument("--runs", type=int, default=None, help="runs per operator (thesis: ECH 10, CCD 7)")
    p.add_argument("--scale", type=float, default=1.0, help="multiplies action durations (small = quick tests)")
    _add_common_out(p)

    p = sub.add_parser("import-tas", help="import features/ groundTruth/ mapping.txt [splits/]")
    p.add_argument("src", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--groups", type=Path, default=None, help="YAML assigning feature rows to groups")
    p.add_argument("--task", default=None)
    p.add_argument("--fps", type=float, default=None)
    p.add_argument("--operator-regex", default=None, help=r"regex with one group, e.g. '^(P\d+)_'")
    p.add_argument("--background", action="append", default=None, metavar="NAME",
                   help="a class that is not an action, excluded from Edit/F1 (repeatable; default: the "
                        "mapping's 'background', 'SIL' or 'bg')")
    p.add_argument("--no-background", action="store_true", help="declare no background class")
    _add_common_out(p)

    p = sub.add_parser("export-tas", help="write a dataset in the TAS layout (+ har_dataset.yaml, so import-tas "
                                          "restores task, operators and 'simulated')")
    p.add_argument("dataset", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--features", default=None, choices=sorted(FEATURE_SETS),
                   help="a feature set (default: every group, pose2d_conf included, so the round trip keeps it)")
    p.add_argument("--fill-missing", default="0", metavar="VALUE|none",
                   help="value written for a missing joint / invalid depth (NaN), recorded as 'missing' in "
                        "groups.yaml so import-tas restores the NaN; default 0 (OpenPose's missing joint, a depth "
                        "camera's invalid pixel); 'none' refuses data with NaN")
    _add_common_out(p)

    p = sub.add_parser("import-csv", help="import a COCO-18 CSV (x,y columns per joint, last column the class)")
    p.add_argument("csv", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--block-frames", type=int, default=100, help="rows per pseudo-recording")
    p.add_argument("--fps", type=float, default=None,
                   help="the rate the rows were recorded at (required: the CSV does not record it)")
    _add_common_out(p)

    p = sub.add_parser("import-openpose", help="import a folder of OpenPose JSON files")
    p.add_argument("folder", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--task", default="openpose")
    p.add_argument("--recording", default=None)
    p.add_argument("--operator", default="")
    p.add_argument("--fps", type=float, default=13.0)
    p.add_argument("--image-size", default=None, help="WxH, e.g. 1920x1080 (needed for normalised coordinates)")
    p.add_argument("--labels", type=Path, default=None, help="segments CSV: start,end,action")
    _add_common_out(p)

    p = sub.add_parser("record", help="record RGB-D frames from a source into a crash-safe recording folder",
                       epilog=SOURCES.describe(), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", help=f"{SOURCES.choices()} (options: below)")
    p.add_argument("out", type=Path)
    p.add_argument("--duration", type=float, default=None, help="seconds (default: until the source ends or Ctrl-C)")
    p.add_argument("--frames", type=int, default=None)
    p.add_argument("--task", default="")
    p.add_argument("--operator", default="")
    p.add_argument("--notes", default="")
    p.add_argument("--color-format", default="jpg", choices=["jpg", "png"])
    _add_common_out(p)

    p = sub.add_parser("recording-info", help="summarise (and validate) a recording folder")
    p.add_argument("recording", type=Path)
    p.add_argument("--validate", action="store_true", help="decode every frame and check it")

    p = sub.add_parser("extract", help="recordings -> a labelled dataset (pose, depth per joint, objects)",
                       epilog=f"{POSE_BACKENDS.describe()}\n\n{OBJECT_SOURCES.describe()}",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recordings", nargs="+", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--task", default="ech", help="params/tasks/<task>.yaml (work pieces, object threshold)")
    p.add_argument("--pose", default="mediapipe", help=f"{POSE_BACKENDS.choices()} (options: below)")
    p.add_argument("--objects", default="markers", help=f"{OBJECT_SOURCES.choices()} (options: below)")
    p.add_argument("--labels-dir", type=Path, default=None, help="segments files <recording id>.csv")
    p.add_argument("--chunk-frames", type=int, default=256)
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--qa-video", action="store_true", help="also write an AVI with skeletons and boxes drawn")
    _add_common_out(p)

    sub.add_parser("live", help="live recognition from a camera, a recording or a replayed dataset, published "
                                "over ZeroMQ (har live --help)", add_help=False)

    p = sub.add_parser("info", help="summarise a dataset")
    p.add_argument("dataset", type=Path)

    p = sub.add_parser("train", help="train and evaluate one model on one feature set; logs to MLflow")
    p.add_argument("dataset", type=Path)
    p.add_argument("--model", required=True, choices=list(registry.names()),
                   help="a registered model (har_utils.models.registry)")
    p.add_argument("--features", default="all", choices=sorted(FEATURE_SETS))
    p.add_argument("--split", default="thesis", help="thesis | loro | operator | kfold:K | tas:N")
    p.add_argument("--profile", default=None, help="params/profiles/<name>.yaml, e.g. quick or thesis")
    p.add_argument("--params", type=Path, default=None, help="YAML of hyper-parameter overrides")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override one hyper-parameter, e.g. --set epochs=3 (repeatable)")
    p.add_argument("--seeds", default=None, metavar="S,S,...",
                   help="train every fold once per weight seed (same split), e.g. 0,1,2; mean ± std reported")
    p.add_argument("--repeats", type=int, default=None, help="train every fold N times (seeds seed .. seed+N-1)")
    p.add_argument("--split-seed", type=int, default=None, help="the seed that draws the split (default 0)")
    p.add_argument("--experiment", default=None, help="MLflow experiment (default har-<task>)")
    p.add_argument("--run-name", default=None)
    p.add_argument("--no-model", action="store_true", help="do not log the model artifact")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser("demo", help="the thesis grid on both simulated tasks via papermill, then feature importance")
    p.add_argument("--profile", default="demo", help="params/profiles/<name>.yaml (demo | quick | thesis)")
    p.add_argument("--grid", default="thesis", help="params/grids/<name>.yaml")
    p.add_argument("--tasks", default="ech,ccd")
    p.add_argument("--workers", type=int, default=None, help="parallel cells (default: number of cores)")
    p.add_argument("--data", type=Path, default=None, help="where the simulated datasets go (default data/)")

    p = sub.add_parser("grid", help="run (or resume) an ablation grid on one dataset via papermill")
    p.add_argument("dataset", type=Path)
    p.add_argument("--grid", default="thesis")
    p.add_argument("--profile", default="quick")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--force", action="store_true", help="re-run cells that already finished")
    p.add_argument("--experiment", default=None)
    p.add_argument("--report-dir", type=Path, default=None)
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="where cells run: local process pool (default) or Ray tasks (optional extra)")
    p.add_argument("--address", default=None,
                   help="Ray cluster: auto, HOST:6379 or ray://HOST:10001 (default: a private local Ray)")
    p.add_argument("--cpus-per-cell", type=int, default=1, help="Ray: CPUs (and torch threads) per cell")

    p = sub.add_parser("server", help="the team tracking server: PostgreSQL + mlflow server on 127.0.0.1")
    p.add_argument("action", choices=["start", "stop", "status", "env"],
                   help="env prints the client's exports: eval \"$(har server env)\"")
    p.add_argument("--dir", type=Path, default=None, help="server folder (default .server/, or HAR_SERVER_DIR)")
    p.add_argument("--port", type=int, default=None, help="MLflow port (default 5001, or HAR_SERVER_PORT)")
    p.add_argument("--auth", action="store_true", help="MLflow's basic-auth app (users in PostgreSQL)")
    p.add_argument("--artifacts", default=None,
                   help="artifact store for --artifacts-destination (default DIR/artifacts; e.g. s3://bucket/mlflow)")

    p = sub.add_parser("broker", help="a local MQTT broker for har live --publish mqtt://: mosquitto on 127.0.0.1, "
                                      "password file, no anonymous access")
    p.add_argument("action", choices=["start", "stop", "status"])
    p.add_argument("--dir", type=Path, default=None, help="broker folder (default .broker/, or HAR_BROKER_DIR)")
    p.add_argument("--port", type=int, default=None, help="port on 127.0.0.1 (default 1883)")

    p = sub.add_parser("importance", help="ELI5 permutation importance + heat map for a run")
    p.add_argument("--run-id", default=None, help="default: the latest grid's cell best on validation accuracy in --experiment")
    p.add_argument("--experiment", default="har-ech")
    p.add_argument("--n-iter", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trust-pickle", action="store_true",
                   help="also load a pickled model logged by an earlier har_utils (a pickle can run arbitrary code: "
                        "only for models you logged yourself)")
    p.add_argument("--report-dir", type=Path, default=None,
                   help="parent folder of the report (default reports/); the report gets its own timestamped "
                        "folder importance_<task>_<run>_<time>/, so the demo's report is never overwritten")
    return ap


def _params_file_overrides(path: Path, model: str) -> dict:
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:   # also a !!python/... tag, which safe_load refuses
        raise ValueError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    if not isinstance(data, dict):
        raise SystemExit(f"{path}: expected a mapping of hyper-parameters")
    if "models" in data or "common" in data:
        return {**(data.get("common") or {}), **((data.get("models") or {}).get(model) or {})}
    return data


def _parse_float(text: str, option: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise SystemExit(f"{option} expects a number or 'none', got {text!r}") from None


def _parse_size(text: str | None):
    if not text:
        return None
    try:
        return list(SIZE.parse(text))
    except ValueError:
        raise SystemExit(f"--image-size expects WxH like 1920x1080, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["live"]:  # live recognition has its own, larger option set
        from .live.runner import live_main
        return live_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return _dispatch(args)
    except (ValueError, FileNotFoundError, FileExistsError, SourceError, SDKMissingError) as e:  # no camera / driver
        print(f"har {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:   # e.g. disk full: name the file; the writers leave nothing half-written behind
        where = f"{e.filename}: " if e.filename else ""
        print(f"har {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2


def _dispatch(args) -> int:
    if args.command == "synth":
        from .sim.simulator import write_synthetic_dataset
        ds = write_synthetic_dataset(args.task, args.out, seed=args.seed, n_operators=args.operators,
                                     runs_per_operator=args.runs, scale=args.scale, overwrite=args.overwrite,
                                     variant=args.variant)
        print(f"wrote {ds} to {args.out} (SIMULATED data)")
    elif args.command == "import-tas":
        from .importers.tas import import_tas
        ds = import_tas(args.src, args.out, groups_yaml=args.groups, task=args.task, fps=args.fps,
                        operator_from=args.operator_regex, overwrite=args.overwrite,
                        background=[] if args.no_background else args.background)
        print(f"wrote {ds} to {args.out}; background classes: {ds.background or 'none'}")
    elif args.command == "export-tas":
        from .importers.tas import export_tas
        fill = None if args.fill_missing.lower() == "none" else _parse_float(args.fill_missing, "--fill-missing")
        export_tas(args.dataset, args.out, feature_set=args.features, overwrite=args.overwrite, fill_missing=fill)
        print(f"wrote the TAS layout to {args.out}")
    elif args.command == "import-csv":
        from .importers.coco18_csv import import_coco18_csv
        if args.fps is None:
            raise ValueError(f"{args.csv}: a COCO-18 CSV does not record its frame rate; pass --fps "
                             "(the rate it was recorded at, e.g. --fps 10)")
        ds = import_coco18_csv(args.csv, args.out, block_frames=args.block_frames, fps=args.fps,
                               overwrite=args.overwrite)
        print(f"wrote {ds} to {args.out}")
    elif args.command == "import-openpose":
        from .importers.openpose import import_openpose
        ds = import_openpose(args.folder, args.out, task=args.task, recording=args.recording,
                             operator=args.operator, fps=args.fps, image_size=_parse_size(args.image_size),
                             labels=args.labels, overwrite=args.overwrite)
        print(f"wrote {ds} to {args.out}")
    elif args.command == "record":
        from .capture.record import record
        meta = {k: v for k, v in {"task": args.task, "operator": args.operator, "notes": args.notes}.items() if v}
        rec = record(args.source, args.out, duration_s=args.duration, frames=args.frames, meta=meta,
                     color_format=args.color_format, overwrite=args.overwrite)
        print(json.dumps(rec.summary(), indent=2, default=str))
    elif args.command == "recording-info":
        from .capture.recording import RecordingReader
        rec = RecordingReader(args.recording)
        print(json.dumps(rec.summary(), indent=2, default=str))
        for issue in rec.issues:
            print(f"note: {issue}")
        if args.validate:
            rec.validate()
            print(f"validated {len(rec)} frames")
    elif args.command == "extract":
        from .core.tasks import load_task
        from .perception.extract import extract_recordings
        from .perception.objects import open_object_source
        from .perception.pose_backends import open_pose_backend
        task = load_task(args.task)
        labels = None
        for p in args.recordings:   # the recordings first: without them the labels do not matter
            if not p.is_dir():
                raise FileNotFoundError(f"{p}: recording folder not found")
        if args.labels_dir:   # a missing or misspelt folder used to give an unlabelled dataset, exit 0
            if not args.labels_dir.is_dir():
                raise FileNotFoundError(f"--labels-dir {args.labels_dir}: no such folder")
            missing = [str(args.labels_dir / f"{p.name}.csv") for p in args.recordings
                       if not (args.labels_dir / f"{p.name}.csv").is_file()]
            if missing:
                raise FileNotFoundError(f"--labels-dir {args.labels_dir}: no segments file for {len(missing)} of the "
                                        f"{len(args.recordings)} recordings: {', '.join(missing[:5])} (label every "
                                        f"recording, or extract the unlabelled ones without --labels-dir)")
            labels = {p.name: args.labels_dir / f"{p.name}.csv" for p in args.recordings}
        ds = extract_recordings([str(p) for p in args.recordings], args.out, pose=open_pose_backend(args.pose),
                                objects=open_object_source(args.objects, task["work_pieces"]), task=args.task,
                                labels=labels, chunk_frames=args.chunk_frames, resume=not args.no_resume,
                                qa_video=args.qa_video, overwrite=args.overwrite)
        print(f"wrote {ds} to {args.out}")
    elif args.command == "info":
        from .core.dataset import read_dataset
        ds = read_dataset(args.dataset, require_labels=False)
        print(ds)
        print(f"fingerprint {ds.fingerprint}; simulated={ds.manifest.simulated}; classes: {', '.join(ds.classes)}")
        if ds.background:
            print(f"background (not actions; excluded from Edit/F1): {', '.join(ds.background)}")
        for r in ds.manifest.recordings:
            print(f"  {r.id:<24} operator={r.operator or '-':<8} frames={r.frames}")
    elif args.command == "train":
        from .experiments.experiment import run_experiment
        from .experiments.mlflow_io import ui_command
        overrides = _params_file_overrides(args.params, args.model) if args.params else {}
        sets = parse_overrides(args.sets)
        check_overrides(args.model, sets)
        overrides.update(sets)
        if args.seeds is not None:
            overrides["seeds"] = args.seeds
        if args.repeats is not None:
            overrides["repeats"] = args.repeats
        if args.split_seed is not None:
            overrides["split_seed"] = args.split_seed
        result = run_experiment(args.dataset, args.model, features=args.features, split=args.split,
                                profile=args.profile, overrides=overrides, experiment=args.experiment,
                                run_name=args.run_name, log_model=not args.no_model, progress=not args.quiet)
        n_folds = len({f.fold.name for f in result.folds})
        n_seeds = len({f.seed for f in result.folds})
        over = f"; mean ± std over {len(result.folds)} runs" if len(result.folds) > 1 else ""
        print(f"run_id {result.run_id}  (experiment {result.experiment!r}; {n_folds} fold(s) x {n_seeds} seed(s){over})")
        print(format_summary(result.summary))
        print(f"look at it: {ui_command()}")
    elif args.command == "demo":
        from .experiments.demo import run_demo
        run_demo(profile=args.profile, data_dir=args.data, tasks=tuple(args.tasks.split(",")), grid=args.grid,
                 workers=args.workers)
    elif args.command == "grid":
        from .experiments.executors import ExecutorError
        from .experiments.grid import run_grid
        from .experiments.mlflow_io import ui_command
        try:
            res = run_grid(args.dataset, grid=args.grid, profile=args.profile, overrides=parse_overrides(args.sets),
                           workers=args.workers, force=args.force, experiment=args.experiment,
                           report_dir=args.report_dir, executor=args.executor, address=args.address,
                           cpus_per_cell=args.cpus_per_cell)
        except ExecutorError as e:
            print(f"har grid: error: {e}", file=sys.stderr)
            return 2
        print(f"parent run {res.parent_run_id}; report {res.report.get('markdown')}")
        print(f"look at it: {ui_command()}")
        return 1 if res.failures else 0
    elif args.command == "server":
        from .experiments import server
        try:
            if args.action == "start":
                server.start(args.dir, port=args.port, auth=args.auth, artifacts=args.artifacts)
            elif args.action == "stop":
                server.stop(args.dir)
            elif args.action == "env":
                import shlex
                for k, v in server.client_env(args.dir).items():
                    print(f"export {k}={shlex.quote(v)}")
            else:
                st = server.status(args.dir)
                up = st["postgres"] and st["mlflow"]
                print(f"{st['url'] or 'no server'} ({st['dir']}): PostgreSQL {'up' if st['postgres'] else 'down'}, "
                      f"MLflow {'up' if st['mlflow'] else 'down'}{', basic auth' if st['auth'] else ''}")
                return 0 if up else 3
        except server.ServerError as e:
            print(f"har server {args.action}: error: {e}", file=sys.stderr)
            return 2
    elif args.command == "broker":
        from .live.broker import command as broker_command
        return broker_command(args.action, args.dir, args.port)
    elif args.command == "importance":
        from .experiments.importance_run import run_importance
        imp = run_importance(run_id=args.run_id, experiment=args.experiment, n_iter=args.n_iter, seed=args.seed,
                             trust_pickle=args.trust_pickle, report_dir=args.report_dir, new_folder=True)
        print(imp.per_group.to_string(index=False, formatters={"importance": percent_points, "std": percent_points}))
        print(f"run {imp.run_id} ({imp.report['selection']['why']}); heat map {imp.report['heatmap']}")
    return 0


def format_summary(summary: dict[str, float]) -> str:
    """Headline test metrics in percent, the one unit a person reads: accuracy, macro-F1 and AUC are
    stored as fractions, Edit and F1@50 already on MS-TCN's 0-100 scale (MLflow keeps both as logged)."""
    keys = [("test_accuracy", "accuracy", 100), ("test_macro_f1", "macro-F1", 100), ("test_auc_macro", "AUC", 100),
            ("test_edit", "Edit", 1), ("test_f1_50", "F1@50", 1)]
    parts = []
    for k, name, scale in keys:
        if k in summary:
            parts.append(f"{name} {scale * summary[k]:.1f} %")
        elif f"{k}_mean" in summary:
            parts.append(f"{name} {scale * summary[k + '_mean']:.1f} ± {scale * summary.get(k + '_std', float('nan')):.1f} %")
    return "   ".join(parts)


def percent_points(value: float) -> str:
    """An accuracy drop (a fraction) as percentage points."""
    return f"{100 * value:.1f} pp"

if __name__ == "__main__":
    sys.exit(main())
