"""`har`: the command line for batch use (the notebooks call the same functions).

har synth {ech,ccd} OUT              simulate a thesis task (a simulator, not the thesis data)
har import-tas SRC OUT               a temporal-action-segmentation dataset (MS-TCN layout)
har export-tas DATASET OUT           ... and back
har import-csv CSV OUT               the COCO-18 CSV layout (e.g. ../shared/data/coco18_csv)
har import-openpose FOLDER OUT       a folder of OpenPose *_keypoints.json files
har import-pose-csv CSV|DIR... OUT   pose CSVs, one per recording (e.g. ../shared/data/reach_to_grasp)
har label-reach-to-grasp DS ONSET OUT  ... labelled rest / reach / transport from its onset/end file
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
import traceback
from pathlib import Path

import yaml

from .capture.sources import SOURCES
from .core.errors import REPORT_BUGS, HarError
from .core.features import FEATURE_SETS
from .core.scheme_strings import SIZE
from .live.options import DEFAULT_ENDPOINT, DEFAULT_STALL_PERIODS, LSTM_MODES, LiveOptions
from .live.sources import LIVE_SOURCES
from .live.targets import PUBLISH_TARGETS
from .models import registry
from .models.hparams import HparamsError, check_overrides, parse_overrides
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
    p.add_argument(
        "--variant",
        default="plain",
        choices=["plain", "realistic"],
        help="realistic: skipped/repeated steps, re-handovers, confusable pieces, detector cross-talk, "
        "recordings cut mid-task (plain follows the task order exactly: decoding's upper bound)",
    )
    p.add_argument("--runs", type=int, default=None, help="runs per operator (thesis: ECH 10, CCD 7)")
    p.add_argument("--scale", type=float, default=1.0, help="multiplies action durations (small = quick tests)")
    _add_common_out(p)
    p.set_defaults(handler=_cmd_synth)

    p = sub.add_parser("import-tas", help="import features/ groundTruth/ mapping.txt [splits/]")
    p.add_argument("src", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--groups", type=Path, default=None, help="YAML assigning feature rows to groups")
    p.add_argument("--task", default=None)
    p.add_argument("--fps", type=float, default=None)
    p.add_argument("--operator-regex", default=None, help=r"regex with one group, e.g. '^(P\d+)_'")
    p.add_argument(
        "--background",
        action="append",
        default=None,
        metavar="NAME",
        help="a class that is not an action, excluded from Edit/F1 (repeatable; default: the "
        "mapping's 'background', 'SIL' or 'bg')",
    )
    p.add_argument("--no-background", action="store_true", help="declare no background class")
    _add_common_out(p)
    p.set_defaults(handler=_cmd_import_tas)

    p = sub.add_parser(
        "export-tas",
        help="write a dataset in the TAS layout (+ har_dataset.yaml, so import-tas "
        "restores task, operators and 'simulated')",
    )
    p.add_argument("dataset", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument(
        "--features",
        default=None,
        choices=sorted(FEATURE_SETS),
        help="a feature set (default: every group, pose2d_conf included, so the round trip keeps it)",
    )
    p.add_argument(
        "--fill-missing",
        default="0",
        metavar="VALUE|none",
        help="value written for a missing joint / invalid depth (NaN), recorded as 'missing' in "
        "groups.yaml so import-tas restores the NaN; default 0 (OpenPose's missing joint, a depth "
        "camera's invalid pixel); 'none' refuses data with NaN",
    )
    _add_common_out(p)
    p.set_defaults(handler=_cmd_export_tas)

    p = sub.add_parser("import-csv", help="import a COCO-18 CSV (x,y columns per joint, last column the class)")
    p.add_argument("csv", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--block-frames", type=int, default=100, help="rows per pseudo-recording")
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="the rate the rows were recorded at (required: the CSV does not record it)",
    )
    _add_common_out(p)
    p.set_defaults(handler=_cmd_import_csv)

    p = sub.add_parser(
        "import-pose-csv",
        help="import pose CSVs, one per recording (<joint>.x/.y/.prob, optional "
        "time column; .csv.gz as is); folders are searched recursively",
    )
    p.add_argument("sources", nargs="+", type=Path, metavar="CSV|FOLDER")
    p.add_argument("out", type=Path)
    p.add_argument("--task", default="pose_csv")
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="the recording rate (required without a time column; with one, default: measured from it)",
    )
    p.add_argument("--operator-regex", default=None, help=r"regex with one group on the file name, e.g. '^(P\d+)_'")
    p.add_argument(
        "--extra-joints",
        choices=["keep", "drop"],
        default="keep",
        help="body joints COCO-18 lacks (e.g. MidHip): keep them in group pose2d_extra, or drop them",
    )
    p.add_argument(
        "--time-faults",
        choices=["error", "drop"],
        default="error",
        help="a time stamp that does not increase: an error, or drop the row (listed in the manifest)",
    )
    _add_common_out(p)
    p.set_defaults(handler=_cmd_import_pose_csv)

    p = sub.add_parser(
        "label-reach-to-grasp",
        help="label an imported Reach-to-Grasp dataset from its onset/end "
        "file: rest / reach / transport (--sized: reach_S/M/L)",
    )
    p.add_argument("dataset", type=Path)
    p.add_argument("onset_end", type=Path, help="RtG_onset_end.csv (Movement, RtG onset, RtG end)")
    p.add_argument("out", type=Path)
    p.add_argument("--sized", action="store_true", help="name the reach after the cube: reach_S / reach_M / reach_L")
    _add_common_out(p)
    p.set_defaults(handler=_cmd_label_reach_to_grasp)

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
    p.set_defaults(handler=_cmd_import_openpose)

    p = sub.add_parser(
        "record",
        help="record RGB-D frames from a source into a crash-safe recording folder",
        epilog=SOURCES.describe(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("source", help=f"{SOURCES.choices()} (options: below)")
    p.add_argument("out", type=Path)
    p.add_argument("--duration", type=float, default=None, help="seconds (default: until the source ends or Ctrl-C)")
    p.add_argument("--frames", type=int, default=None)
    p.add_argument("--task", default="")
    p.add_argument("--operator", default="")
    p.add_argument("--notes", default="")
    p.add_argument("--color-format", default="jpg", choices=["jpg", "png"])
    _add_common_out(p)
    p.set_defaults(handler=_cmd_record)

    p = sub.add_parser("recording-info", help="summarise (and validate) a recording folder")
    p.add_argument("recording", type=Path)
    p.add_argument("--validate", action="store_true", help="decode every frame and check it")
    p.set_defaults(handler=_cmd_recording_info)

    p = sub.add_parser(
        "extract",
        help="recordings -> a labelled dataset (pose, depth per joint, objects)",
        epilog=f"{POSE_BACKENDS.describe()}\n\n{OBJECT_SOURCES.describe()}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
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
    p.set_defaults(handler=_cmd_extract)

    p = sub.add_parser(
        "live",
        help="live recognition from a camera, a recording or a replayed dataset, published "
        "over ZeroMQ (har live --help)",
        description="Live action recognition: frames -> model -> JSON prediction messages on a "
        "ZeroMQ PUB socket (docs/stream_schema.md).",
        epilog="\n\n".join(r.describe() for r in (LIVE_SOURCES, POSE_BACKENDS, OBJECT_SOURCES, PUBLISH_TARGETS)),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--model",
        required=True,
        help="MLflow model URI: runs:/<run id>/model or models:/<name>/<version>, or a model folder",
    )
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="also load a pickled model logged by an earlier har_utils (a pickle can run arbitrary code: "
        "only for models you logged yourself)",
    )
    p.add_argument("--source", required=True, help=f"{LIVE_SOURCES.choices()} (options: below)")
    p.add_argument("--recording", help="recording id for replay: (default: the dataset's first)")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed factor (replay:)")
    p.add_argument("--as-fast-as-possible", action="store_true", help="replay without pacing (every frame processed)")
    p.add_argument("--pose", default="mediapipe", help=f"pose backend for image sources: {POSE_BACKENDS.choices()}")
    p.add_argument(
        "--objects", default="none", help=f"work-piece detector for image sources: {OBJECT_SOURCES.choices()}"
    )
    p.add_argument(
        "--endpoint",
        default=DEFAULT_ENDPOINT,
        help=f"ZeroMQ endpoint to bind (default {DEFAULT_ENDPOINT}: this machine only)",
    )
    p.add_argument(
        "--publish",
        action="append",
        metavar="TARGET",
        help=f"publish here instead (repeatable; default: ZeroMQ on --endpoint): {PUBLISH_TARGETS.choices()}",
    )
    p.add_argument("--no-publish", action="store_true", help="do not open a socket; print/summary only")
    p.add_argument(
        "--wait-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="wait for N subscribers before the first frame (slow-joiner handshake)",
    )
    p.add_argument("--subscriber-timeout", type=float, default=10.0)
    p.add_argument(
        "--lstm-mode",
        choices=LSTM_MODES,
        default="staggered",
        help="staggered/window: exact; carried: cheaper, approximate (see har_utils.live.streaming)",
    )
    p.add_argument("--decode-lag", type=int, help="online task-order decoding with this many frames of delay")
    p.add_argument(
        "--stall-periods",
        type=float,
        default=DEFAULT_STALL_PERIODS,
        help="frame periods without a frame before gap messages start",
    )
    p.add_argument("--max-frames", type=int)
    p.add_argument("--max-seconds", type=float)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument(
        "--sequential",
        action="store_true",
        help="run pose, features, model and publishing one after the other (no pose thread)",
    )
    p.add_argument("--print", dest="echo", action="store_true", help="print one line per message")
    p.add_argument("--summary", help="write the run summary as JSON to this file")
    p.set_defaults(handler=_cmd_live)

    p = sub.add_parser("info", help="summarise a dataset")
    p.add_argument("dataset", type=Path)
    p.set_defaults(handler=_cmd_info)

    p = sub.add_parser("train", help="train and evaluate one model on one feature set; logs to MLflow")
    p.add_argument("dataset", type=Path)
    p.add_argument(
        "--model", required=True, choices=list(registry.names()), help="a registered model (har_utils.models.registry)"
    )
    p.add_argument("--features", default="all", choices=sorted(FEATURE_SETS))
    p.add_argument("--split", default="thesis", help="thesis | loro | operator | kfold:K | tas:N")
    p.add_argument("--profile", default=None, help="params/profiles/<name>.yaml, e.g. quick or thesis")
    p.add_argument("--params", type=Path, default=None, help="YAML of hyper-parameter overrides")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one hyper-parameter, e.g. --set epochs=3 (repeatable)",
    )
    p.add_argument(
        "--seeds",
        default=None,
        metavar="S,S,...",
        help="train every fold once per weight seed (same split), e.g. 0,1,2; mean ± std reported",
    )
    p.add_argument("--repeats", type=int, default=None, help="train every fold N times (seeds seed .. seed+N-1)")
    p.add_argument("--split-seed", type=int, default=None, help="the seed that draws the split (default 0)")
    p.add_argument("--experiment", default=None, help="MLflow experiment (default har-<task>)")
    p.add_argument("--run-name", default=None)
    p.add_argument("--no-model", action="store_true", help="do not log the model artifact")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_cmd_train)

    p = sub.add_parser("demo", help="the thesis grid on both simulated tasks via papermill, then feature importance")
    p.add_argument("--profile", default="demo", help="params/profiles/<name>.yaml (demo | quick | thesis)")
    p.add_argument("--grid", default="thesis", help="params/grids/<name>.yaml")
    p.add_argument("--tasks", default="ech,ccd")
    p.add_argument("--workers", type=int, default=None, help="parallel cells (default: number of cores)")
    p.add_argument("--data", type=Path, default=None, help="where the simulated datasets go (default data/)")
    p.set_defaults(handler=_cmd_demo)

    p = sub.add_parser("grid", help="run (or resume) an ablation grid on one dataset via papermill")
    p.add_argument("dataset", type=Path)
    p.add_argument("--grid", default="thesis")
    p.add_argument("--profile", default="quick")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--force", action="store_true", help="re-run cells that already finished")
    p.add_argument("--experiment", default=None)
    p.add_argument("--report-dir", type=Path, default=None)
    p.add_argument(
        "--executor",
        choices=["local", "ray"],
        default="local",
        help="where cells run: local process pool (default) or Ray tasks (optional extra)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster: auto, HOST:6379 or ray://HOST:10001 (default: a private local Ray)",
    )
    p.add_argument("--cpus-per-cell", type=int, default=1, help="Ray: CPUs (and torch threads) per cell")
    p.set_defaults(handler=_cmd_grid)

    p = sub.add_parser("server", help="the team tracking server: PostgreSQL + mlflow server on 127.0.0.1")
    p.add_argument(
        "action",
        choices=["start", "stop", "status", "env"],
        help='env prints the client\'s exports: eval "$(har server env)"',
    )
    p.add_argument("--dir", type=Path, default=None, help="server folder (default .server/, or HAR_SERVER_DIR)")
    p.add_argument("--port", type=int, default=None, help="MLflow port (default 5001, or HAR_SERVER_PORT)")
    p.add_argument("--auth", action="store_true", help="MLflow's basic-auth app (users in PostgreSQL)")
    p.add_argument(
        "--artifacts",
        default=None,
        help="artifact store for --artifacts-destination (default DIR/artifacts; e.g. s3://bucket/mlflow)",
    )
    p.set_defaults(handler=_cmd_server)

    p = sub.add_parser(
        "broker",
        help="a local MQTT broker for har live --publish mqtt://: mosquitto on 127.0.0.1, "
        "password file, no anonymous access",
    )
    p.add_argument("action", choices=["start", "stop", "status"])
    p.add_argument("--dir", type=Path, default=None, help="broker folder (default .broker/, or HAR_BROKER_DIR)")
    p.add_argument("--port", type=int, default=None, help="port on 127.0.0.1 (default 1883)")
    p.set_defaults(handler=_cmd_broker)

    p = sub.add_parser("importance", help="ELI5 permutation importance + heat map for a run")
    p.add_argument(
        "--run-id", default=None, help="default: the latest grid's cell best on validation accuracy in --experiment"
    )
    p.add_argument("--experiment", default="har-ech")
    p.add_argument("--n-iter", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="also load a pickled model logged by an earlier har_utils (a pickle can run arbitrary code: "
        "only for models you logged yourself)",
    )
    p.add_argument(
        "--report-dir",
        type=Path,
        default=None,
        help="parent folder of the report (default reports/); the report gets its own timestamped "
        "folder importance_<task>_<run>_<time>/, so the demo's report is never overwritten",
    )
    p.set_defaults(handler=_cmd_importance)

    return ap


def _params_file_overrides(path: Path, model: str) -> dict:
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:  # also a !!python/... tag, which safe_load refuses
        raise HparamsError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from e
    if not isinstance(data, dict):
        raise SystemExit(f"{path}: expected a mapping of hyper-parameters")
    if "models" in data or "common" in data:
        return {**(data.get("common") or {}), **((data.get("models") or {}).get(model) or {})}
    return data


def _parse_float(text: str, option: str) -> float:
    try:
        return float(text)
    except ValueError as e:
        raise SystemExit(f"{option} expects a number or 'none', got {text!r}") from e


def _parse_size(text: str | None):
    if not text:
        return None
    try:
        return list(SIZE.parse(text))
    except ValueError as e:
        raise SystemExit(f"--image-size expects WxH like 1920x1080, got {text!r}") from e


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except HarError as e:  # the user's input, files, device or configuration
        print(f"har {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # no such file, disk full, ...: name the file; the writers leave nothing half-written
        where = f"{e.filename}: " if e.filename else ""  # our own FileNotFoundError(message) has no filename
        print(f"har {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except Exception:  # not the user's mistake: show where it happened
        traceback.print_exc()
        print(f"har {args.command}: this is a bug in har_utils, {REPORT_BUGS}", file=sys.stderr)
        return 1


# ----------------------------------------------------------------------------- one handler per sub-command
# Each gets the parsed arguments and returns the exit code; main() turns a user's error into one line.


def _cmd_synth(args) -> int:
    from .sim.simulator import write_synthetic_dataset

    ds = write_synthetic_dataset(
        args.task,
        args.out,
        seed=args.seed,
        n_operators=args.operators,
        runs_per_operator=args.runs,
        scale=args.scale,
        overwrite=args.overwrite,
        variant=args.variant,
    )
    print(f"wrote {ds} to {args.out} (SIMULATED data)")
    return 0


def _cmd_import_tas(args) -> int:
    from .importers.tas import import_tas

    ds = import_tas(
        args.src,
        args.out,
        groups_yaml=args.groups,
        task=args.task,
        fps=args.fps,
        operator_from=args.operator_regex,
        overwrite=args.overwrite,
        background=[] if args.no_background else args.background,
    )
    print(f"wrote {ds} to {args.out}; background classes: {ds.background or 'none'}")
    return 0


def _cmd_export_tas(args) -> int:
    from .importers.tas import export_tas

    fill = None if args.fill_missing.lower() == "none" else _parse_float(args.fill_missing, "--fill-missing")
    export_tas(args.dataset, args.out, feature_set=args.features, overwrite=args.overwrite, fill_missing=fill)
    print(f"wrote the TAS layout to {args.out}")
    return 0


def _cmd_import_csv(args) -> int:
    from .importers.coco18_csv import Coco18CsvError, import_coco18_csv

    if args.fps is None:
        raise Coco18CsvError(
            f"{args.csv}: a COCO-18 CSV does not record its frame rate; pass --fps "
            "(the rate it was recorded at, e.g. --fps 10)"
        )
    ds = import_coco18_csv(args.csv, args.out, block_frames=args.block_frames, fps=args.fps, overwrite=args.overwrite)
    print(f"wrote {ds} to {args.out}")
    return 0


def _cmd_import_openpose(args) -> int:
    from .importers.openpose import import_openpose

    ds = import_openpose(
        args.folder,
        args.out,
        task=args.task,
        recording=args.recording,
        operator=args.operator,
        fps=args.fps,
        image_size=_parse_size(args.image_size),
        labels=args.labels,
        overwrite=args.overwrite,
    )
    print(f"wrote {ds} to {args.out}")
    return 0


def _cmd_record(args) -> int:
    from .capture.record import record

    meta = {k: v for k, v in {"task": args.task, "operator": args.operator, "notes": args.notes}.items() if v}
    rec = record(
        args.source,
        args.out,
        duration_s=args.duration,
        frames=args.frames,
        meta=meta,
        color_format=args.color_format,
        overwrite=args.overwrite,
    )
    print(json.dumps(rec.summary(), indent=2, default=str))
    return 0


def _cmd_recording_info(args) -> int:
    from .capture.recording import RecordingReader

    rec = RecordingReader(args.recording)
    print(json.dumps(rec.summary(), indent=2, default=str))
    for issue in rec.issues:
        print(f"note: {issue}")
    if args.validate:
        rec.validate()
        print(f"validated {len(rec)} frames")
    return 0


def _cmd_extract(args) -> int:
    from .core.tasks import load_task
    from .perception.extract import extract_recordings
    from .perception.objects import open_object_source
    from .perception.pose_backends import open_pose_backend

    task = load_task(args.task)
    labels = None
    for p in args.recordings:  # the recordings first: without them the labels do not matter
        if not p.is_dir():
            raise FileNotFoundError(f"{p}: recording folder not found")
    if args.labels_dir:  # a missing or misspelt folder used to give an unlabelled dataset, exit 0
        if not args.labels_dir.is_dir():
            raise FileNotFoundError(f"--labels-dir {args.labels_dir}: no such folder")
        missing = [
            str(args.labels_dir / f"{p.name}.csv")
            for p in args.recordings
            if not (args.labels_dir / f"{p.name}.csv").is_file()
        ]
        if missing:
            raise FileNotFoundError(
                f"--labels-dir {args.labels_dir}: no segments file for {len(missing)} of the "
                f"{len(args.recordings)} recordings: {', '.join(missing[:5])} (label every "
                f"recording, or extract the unlabelled ones without --labels-dir)"
            )
        labels = {p.name: args.labels_dir / f"{p.name}.csv" for p in args.recordings}
    ds = extract_recordings(
        [str(p) for p in args.recordings],
        args.out,
        pose=open_pose_backend(args.pose),
        objects=open_object_source(args.objects, task["work_pieces"]),
        task=args.task,
        labels=labels,
        chunk_frames=args.chunk_frames,
        resume=not args.no_resume,
        qa_video=args.qa_video,
        overwrite=args.overwrite,
    )
    print(f"wrote {ds} to {args.out}")
    return 0


def _cmd_live(args) -> int:
    """0 ok, 1 the source or a stage failed (the summary of what ran is still printed), 2 bad arguments."""
    from .capture.sources import source_is_paced
    from .core.atomic import write_text_atomic
    from .live.runner import LiveSourceError, run_live
    from .live.sources import open_live_source
    from .live.streaming import load_model
    from .live.targets import open_outlets

    try:
        loaded = load_model(args.model, trust_pickle=args.trust_pickle)
        source, featurizer = open_live_source(
            args.source,
            loaded,
            recording=args.recording,
            realtime=not args.as_fast_as_possible,
            speed=args.speed,
            pose=args.pose,
            objects=args.objects,
        )
    except ImportError as e:  # a pose backend's missing package (the rest main() answers)
        print(f"har live: error: {e}", file=sys.stderr)
        return 2
    outlets = (
        open_outlets(
            args.publish,
            model_id=loaded.model_id,
            endpoint=args.endpoint,
            config={
                "source": args.source,
                "lstm_mode": args.lstm_mode,
                "decode_lag": args.decode_lag,
                "classes": loaded.classes,
            },
        )
        if args.publish and not args.no_publish
        else None
    )
    try:
        realtime = (not args.as_fast_as_possible) if featurizer is None else source_is_paced(args.source)
        options = LiveOptions(
            endpoint=args.endpoint,
            realtime=realtime,
            lstm_mode=args.lstm_mode,
            decode_lag=args.decode_lag,
            stall_periods=args.stall_periods,
            max_frames=args.max_frames,
            max_seconds=args.max_seconds,
            wait_for_subscribers=args.wait_subscribers,
            subscriber_timeout=args.subscriber_timeout,
            threads=args.threads,
            pipeline=not args.sequential,
        )
        summary = run_live(
            source,
            loaded,
            options,
            features=featurizer,
            publish=outlets or not args.no_publish,
            on_message=_echoer(source) if args.echo else None,
        )
        code = 0
    except LiveSourceError as e:
        print(f"har live: error: {e}", file=sys.stderr)
        summary, code = e.summary, 1
    finally:
        if outlets is not None:
            outlets.close()
    print(summary.table())
    if outlets is not None:
        print(outlets.table())
    if args.summary:
        write_text_atomic(
            args.summary,
            json.dumps(
                {**summary.to_dict(), **({"outlets": outlets.report()} if outlets is not None else {})}, indent=2
            ),
        )
    return code


def _echo(message: dict, truth: dict | None = None) -> None:
    """`har live --print`: one line per message; with `truth` (frame -> true label, a replay) the true
    label beside it."""
    if message["gap"]:
        print(f"#{message['seq']:<6} GAP {message['gap_seconds']:.2f} s since frame {message['frame']}", flush=True)
        return
    flags = " low" if message["low_confidence"] else ""
    flags += " no-person" if message["no_person"] else ""
    decoded = f"  decoded[{message['decoded']['frame']}]={message['decoded']['action']}" if message["decoded"] else ""
    true = ""
    if truth is not None:
        label = truth.get(int(message["frame"]))
        true = f"  true={label} {'ok' if label == message['action'] else 'WRONG'}" if label is not None else ""
    print(
        f"#{message['seq']:<6} frame {message['frame']:<6} {message['action']:<22} {message['confidence']:.2f}"
        f"{flags}  {message['latency_ms']:.1f} ms{true}{decoded}",
        flush=True,
    )


def _echoer(source):
    """`--print`'s callback: a replay knows the true labels, so they are printed beside the prediction."""
    from .live.replay import FeatureReplaySource

    labels = getattr(source, "labels", None)
    if isinstance(source, FeatureReplaySource) and labels is not None:
        truth = {int(f): lab for f, lab in zip(source.frames, labels) if lab is not None}
        return lambda message: _echo(message, truth)
    return _echo


def _cmd_info(args) -> int:
    from .core.dataset import read_dataset

    ds = read_dataset(args.dataset, require_labels=False)
    print(ds)
    print(f"fingerprint {ds.fingerprint}; simulated={ds.manifest.simulated}; classes: {', '.join(ds.classes)}")
    if ds.background:
        print(f"background (not actions; excluded from Edit/F1): {', '.join(ds.background)}")
    for r in ds.manifest.recordings:
        print(f"  {r.id:<24} operator={r.operator or '-':<8} frames={r.frames}")
    return 0


def _cmd_train(args) -> int:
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
    result = run_experiment(
        args.dataset,
        args.model,
        features=args.features,
        split=args.split,
        profile=args.profile,
        overrides=overrides,
        experiment=args.experiment,
        run_name=args.run_name,
        log_model=not args.no_model,
        progress=not args.quiet,
    )
    n_folds = len({f.fold.name for f in result.folds})
    n_seeds = len({f.seed for f in result.folds})
    over = f"; mean ± std over {len(result.folds)} runs" if len(result.folds) > 1 else ""
    print(f"run_id {result.run_id}  (experiment {result.experiment!r}; {n_folds} fold(s) x {n_seeds} seed(s){over})")
    print(format_summary(result.summary))
    print(f"look at it: {ui_command()}")
    return 0


def _cmd_demo(args) -> int:
    from .experiments.demo import run_demo

    run_demo(
        profile=args.profile,
        data_dir=args.data,
        tasks=tuple(args.tasks.split(",")),
        grid=args.grid,
        workers=args.workers,
    )
    return 0


def _cmd_grid(args) -> int:
    from .experiments.executors import ExecutorError
    from .experiments.grid import run_grid
    from .experiments.mlflow_io import ui_command

    try:
        res = run_grid(
            args.dataset,
            grid=args.grid,
            profile=args.profile,
            overrides=parse_overrides(args.sets),
            workers=args.workers,
            force=args.force,
            experiment=args.experiment,
            report_dir=args.report_dir,
            executor=args.executor,
            address=args.address,
            cpus_per_cell=args.cpus_per_cell,
        )
    except ExecutorError as e:
        print(f"har grid: error: {e}", file=sys.stderr)
        return 2
    print(f"parent run {res.parent_run_id}; report {res.report.get('markdown')}")
    print(f"look at it: {ui_command()}")
    return 1 if res.failures else 0


def _cmd_broker(args) -> int:
    from .live.broker import command as broker_command

    return broker_command(args.action, args.dir, args.port)


def _cmd_server(args) -> int:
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
            print(
                f"{st['url'] or 'no server'} ({st['dir']}): PostgreSQL {'up' if st['postgres'] else 'down'}, "
                f"MLflow {'up' if st['mlflow'] else 'down'}{', basic auth' if st['auth'] else ''}"
            )
            return 0 if up else 3
    except server.ServerError as e:
        print(f"har server {args.action}: error: {e}", file=sys.stderr)
        return 2
    return 0


def _cmd_importance(args) -> int:
    from .experiments.importance_run import run_importance

    imp = run_importance(
        run_id=args.run_id,
        experiment=args.experiment,
        n_iter=args.n_iter,
        seed=args.seed,
        trust_pickle=args.trust_pickle,
        report_dir=args.report_dir,
        new_folder=True,
    )
    print(imp.per_group.to_string(index=False, formatters={"importance": percent_points, "std": percent_points}))
    print(f"run {imp.run_id} ({imp.report['selection']['why']}); heat map {imp.report['heatmap']}")
    return 0


def _cmd_import_pose_csv(args) -> int:
    from .importers.pose_csv import import_pose_csv

    ds = import_pose_csv(
        args.sources,
        args.out,
        task=args.task,
        fps=args.fps,
        operator_regex=args.operator_regex,
        extra_joints=args.extra_joints,
        time_faults=args.time_faults,
        overwrite=args.overwrite,
    )
    dropped = ds.manifest.extra["time"].get("n_dropped_rows", 0)
    print(
        f"wrote {ds} to {args.out}; fps {ds.manifest.fps:.2f} ({ds.manifest.extra['time']['fps']})"
        + (f"; {dropped} rows with a time stamp that did not increase dropped" if dropped else "")
    )
    return 0


def _cmd_label_reach_to_grasp(args) -> int:
    from .importers.reach_to_grasp import label_reach_to_grasp

    ds = label_reach_to_grasp(args.dataset, args.onset_end, args.out, sized=args.sized, overwrite=args.overwrite)
    print(f"wrote {ds} to {args.out}; classes: {', '.join(ds.classes)}")
    return 0


def format_summary(summary: dict[str, float]) -> str:
    """Headline test metrics in percent, the one unit a person reads: accuracy, macro-F1 and AUC are
    stored as fractions, Edit and F1@50 already on MS-TCN's 0-100 scale (MLflow keeps both as logged)."""
    keys = [
        ("test_accuracy", "accuracy", 100),
        ("test_macro_f1", "macro-F1", 100),
        ("test_auc_macro", "AUC", 100),
        ("test_edit", "Edit", 1),
        ("test_f1_50", "F1@50", 1),
    ]
    parts = []
    for k, name, scale in keys:
        if k in summary:
            parts.append(f"{name} {scale * summary[k]:.1f} %")
        elif f"{k}_mean" in summary:
            parts.append(
                f"{name} {scale * summary[k + '_mean']:.1f} ± {scale * summary.get(k + '_std', float('nan')):.1f} %"
            )
    return "   ".join(parts)


def percent_points(value: float) -> str:
    """An accuracy drop (a fraction) as percentage points."""
    return f"{100 * value:.1f} pp"


if __name__ == "__main__":
    sys.exit(main())
