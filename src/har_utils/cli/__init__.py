"""`har`: the command line for batch use (the notebooks call the same functions).

har synth {ech,ccd} OUT              simulate a thesis task (a simulator, not the thesis data)
har import-tas SRC OUT               a temporal-action-segmentation dataset (MS-TCN layout)
har export-tas DATASET OUT           ... and back
har import-csv CSV OUT               the COCO-18 CSV layout (e.g. ../shared/data/coco18_csv)
har import-openpose FOLDER OUT       a folder of OpenPose *_keypoints.json files
har import-pose-csv CSV|DIR... OUT   pose CSVs, one per recording (e.g. ../shared/data/reach_to_grasp)
har label-reach-to-grasp DS ONSET OUT  ... labelled rest / reach / transport from its onset/end file
har calibrate-operators DS OUT       each operator's usual hand opening, group opcal (step operator_scale)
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
import sys
import traceback
from pathlib import Path

from ..capture.source_registry import SOURCES
from ..core.errors import REPORT_BUGS, HarError
from ..core.features import FEATURE_SETS, HANDS2D
from ..live.options import DEFAULT_BUDGET_MS, DEFAULT_ENDPOINT, DEFAULT_STALL_PERIODS, LSTM_MODES
from ..live.sources import LIVE_SOURCES
from ..live.targets import PUBLISH_TARGETS
from ..models import registry
from ..perception.object_registry import OBJECT_SOURCES
from ..perception.pose_backends import POSE_BACKENDS
from .handlers import (
    _cmd_broker,
    _cmd_calibrate_operators,
    _cmd_demo,
    _cmd_export_tas,
    _cmd_extract,
    _cmd_grid,
    _cmd_import_csv,
    _cmd_import_openpose,
    _cmd_import_pose_csv,
    _cmd_import_tas,
    _cmd_importance,
    _cmd_info,
    _cmd_label_reach_to_grasp,
    _cmd_live,
    _cmd_record,
    _cmd_recording_info,
    _cmd_server,
    _cmd_synth,
    _cmd_train,
    format_summary,
    percent_points,
)

__all__ = ["build_parser", "format_summary", "main", "percent_points"]


def _add_common_out(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")


def _add_gaps(p: argparse.ArgumentParser) -> None:
    """What labels_from_segments does with frames no segment covers (core.labels)."""
    p.add_argument(
        "--gaps",
        choices=["error", "background"],
        default="error",
        help="frames no segment covers: an error naming the first, or labelled --background",
    )
    p.add_argument(
        "--background",
        default="transition",
        metavar="NAME",
        help="with --gaps background: the class of uncovered frames, not an action (default transition)",
    )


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

    p = sub.add_parser(
        "calibrate-operators",
        help="a copy of a dataset with each operator's usual hand opening (group opcal), for the "
        "preprocessing step operator_scale",
    )
    p.add_argument("dataset", type=Path, help="a dataset with the hands2d group and an operator per recording")
    p.add_argument("out", type=Path)
    _add_common_out(p)
    p.set_defaults(handler=_cmd_calibrate_operators)

    p = sub.add_parser("import-openpose", help="import a folder of OpenPose JSON files")
    p.add_argument("folder", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--task", default="openpose")
    p.add_argument("--recording", default=None)
    p.add_argument("--operator", default="")
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="the rate of the video OpenPose ran on (its JSON files do not record it); default 13, the "
        "thesis's Kinect v2 rate, assumed and said so",
    )
    p.add_argument("--image-size", default=None, help="WxH, e.g. 1920x1080 (needed for normalised coordinates)")
    p.add_argument("--labels", type=Path, default=None, help="segments CSV: start,end,action")
    _add_gaps(p)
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
    p.add_argument(
        "--with",
        dest="with_groups",
        action="append",
        default=[],
        choices=[HANDS2D],
        metavar="GROUP",
        help=f"also extract this optional feature group: {HANDS2D} (both hands' 21 points and their "
        f"{HANDS2D}_conf, from a --pose backend that gives hands: mediapipe)",
    )
    p.add_argument("--labels-dir", type=Path, default=None, help="segments files <recording id>.csv")
    _add_gaps(p)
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
    p.add_argument(
        "--pose",
        default="mediapipe",
        help=f"pose backend for image sources: {POSE_BACKENDS.choices()} (opened with hands for a model "
        "trained with hands2d)",
    )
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
    p.add_argument(
        "--calibration",
        type=Path,
        metavar="DATASET",
        help="a dataset written by har calibrate-operators: the operator's calibration, for a model with the "
        "preprocessing step operator_scale (with --operator)",
    )
    p.add_argument("--operator", help="whose calibration --calibration reads (an operator of that dataset)")
    p.add_argument(
        "--budget-ms",
        type=float,
        default=DEFAULT_BUDGET_MS,
        help=f"latency budget camera to message (default {DEFAULT_BUDGET_MS:g}): the pose runs on the newest "
        "frame only when it fits, the frames between carry its pose (pose_fresh, pose_age_ms); 0: no budget",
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
