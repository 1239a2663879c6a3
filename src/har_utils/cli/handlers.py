"""The handlers of `har`'s sub-commands (`har_utils.cli` builds the parsers and calls them).

Each gets the parsed arguments and returns the exit code; `cli.main` turns a user's error (a
`HarError` or an `OSError`) into one line and anything else into a bug report.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..core.scheme_strings import SIZE
from ..live.options import LiveOptions

# Imports that take time (YAML, torch, MLflow, ...) are made in the handler that needs them:
# `har --help` and an argument error should answer at once (benchmarks/bench_cli.py).


def _params_file_overrides(path: Path, model: str) -> dict:
    import yaml

    from ..models.hparams import HparamsError, params_file_overrides

    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:  # also a !!python/... tag, which safe_load refuses
        raise HparamsError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from e
    if not isinstance(data, dict):
        raise SystemExit(f"{path}: expected a mapping of hyper-parameters")
    return params_file_overrides(data, model, path)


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


def _cmd_synth(args) -> int:
    from ..sim.simulator import write_synthetic_dataset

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
    from ..importers.tas import import_tas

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
    from ..importers.tas import export_tas

    fill = None if args.fill_missing.lower() == "none" else _parse_float(args.fill_missing, "--fill-missing")
    export_tas(args.dataset, args.out, feature_set=args.features, overwrite=args.overwrite, fill_missing=fill)
    print(f"wrote the TAS layout to {args.out}")
    return 0


def _cmd_import_csv(args) -> int:
    from ..importers.coco18_csv import Coco18CsvError, import_coco18_csv

    if args.fps is None:
        raise Coco18CsvError(
            f"{args.csv}: a COCO-18 CSV does not record its frame rate; pass --fps "
            "(the rate it was recorded at, e.g. --fps 10)"
        )
    ds = import_coco18_csv(args.csv, args.out, block_frames=args.block_frames, fps=args.fps, overwrite=args.overwrite)
    print(f"wrote {ds} to {args.out}")
    return 0


def _cmd_import_openpose(args) -> int:
    from ..importers.openpose import import_openpose

    ds = import_openpose(
        args.folder,
        args.out,
        task=args.task,
        recording=args.recording,
        operator=args.operator,
        fps=args.fps,
        image_size=_parse_size(args.image_size),
        labels=args.labels,
        gaps=args.gaps,
        background=args.background,
        overwrite=args.overwrite,
    )
    said = ds.manifest.extra["time"]["fps"]
    print(f"wrote {ds} to {args.out}; fps {ds.manifest.fps:g} ({said if said != 'given' else 'given by --fps'})")
    return 0


def _cmd_record(args) -> int:
    from ..capture.record import record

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
    from ..capture.recording import RecordingReader

    rec = RecordingReader(args.recording)
    print(json.dumps(rec.summary(), indent=2, default=str))
    for issue in rec.issues:
        print(f"note: {issue}")
    if args.validate:
        rec.validate()
        print(f"validated {len(rec)} frames")
    return 0


def _cmd_extract(args) -> int:
    from ..core.features import HANDS2D
    from ..core.tasks import load_task
    from ..perception.extract import extract_recordings
    from ..perception.object_registry import open_object_source
    from ..perception.pose_backends import open_pose_backend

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
        pose=open_pose_backend(args.pose, hands=True) if HANDS2D in args.with_groups else open_pose_backend(args.pose),
        objects=open_object_source(args.objects, task["work_pieces"]),
        task=args.task,
        labels=labels,
        gaps=args.gaps,
        background=args.background,
        chunk_frames=args.chunk_frames,
        resume=not args.no_resume,
        qa_video=args.qa_video,
        overwrite=args.overwrite,
    )
    print(f"wrote {ds} to {args.out}")
    return 0


def _cmd_live(args) -> int:
    """0 ok, 1 the source or a stage failed (the summary of what ran is still printed), 2 bad arguments."""
    from ..capture.source_registry import source_is_paced
    from ..core.atomic import write_text_atomic
    from ..live.runner import LiveSourceError, run_live
    from ..live.sources import open_live_source
    from ..live.streaming import load_model
    from ..live.targets import open_outlets

    if (args.calibration is None) != (args.operator is None):
        print("har live: error: --calibration DATASET and --operator NAME go together", file=sys.stderr)
        return 2
    calibration = None
    if args.calibration is not None:
        from ..models.operator_calibration import live_reference

        calibration = live_reference(args.calibration, args.operator)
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
            calibration=list(calibration or {}),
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
            budget_ms=args.budget_ms if args.budget_ms and args.budget_ms > 0 else None,
            calibration=calibration,
        )
        summary = run_live(
            source,
            loaded,
            options,
            features=featurizer,
            publish=outlets or not args.no_publish,
            on_message=_echoer(source) if args.echo else None,
            on_note=lambda line: print(f"har live: {line}", file=sys.stderr, flush=True),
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
    from ..live.replay import FeatureReplaySource

    labels = getattr(source, "labels", None)
    if isinstance(source, FeatureReplaySource) and labels is not None:
        truth = {int(f): lab for f, lab in zip(source.frames, labels) if lab is not None}
        return lambda message: _echo(message, truth)
    return _echo


def _cmd_info(args) -> int:
    from ..core.dataset import read_dataset

    ds = read_dataset(args.dataset, require_labels=False)
    print(ds)
    print(f"fingerprint {ds.fingerprint}; simulated={ds.manifest.simulated}; classes: {', '.join(ds.classes)}")
    if ds.background:
        print(f"background (not actions; excluded from Edit/F1): {', '.join(ds.background)}")
    for r in ds.manifest.recordings:
        print(f"  {r.id:<24} operator={r.operator or '-':<8} frames={r.frames}")
    return 0


def _cmd_train(args) -> int:
    from ..experiments.experiment import run_experiment
    from ..experiments.mlflow_io import ui_command
    from ..models.hparams import check_overrides, parse_overrides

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
    if not args.no_model and len(result.folds) == 1:
        from ..experiments.model_io import run_models

        for name, uri in run_models(result.run_id):
            print(f"model {uri}  ({name}; har's loaders also take runs:/{result.run_id}/model)")
    print(format_summary(result.summary))
    print(f"look at it: {ui_command(result.experiment)}")
    return 0


def _cmd_demo(args) -> int:
    from ..experiments.demo import run_demo

    run_demo(
        profile=args.profile,
        data_dir=args.data,
        tasks=tuple(args.tasks.split(",")),
        grid=args.grid,
        workers=args.workers,
    )
    return 0


def _cmd_grid(args) -> int:
    from ..experiments.executors import ExecutorError
    from ..experiments.grid import run_grid
    from ..experiments.mlflow_io import ui_command
    from ..models.hparams import parse_overrides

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
    print(f"look at it: {ui_command(res.experiment)}")
    return 1 if res.failures else 0


def _cmd_broker(args) -> int:
    from ..live.broker import command as broker_command

    return broker_command(args.action, args.dir, args.port)


def _cmd_server(args) -> int:
    from ..experiments import server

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
    from ..experiments.importance_run import run_importance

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
    from ..importers.pose_csv import import_pose_csv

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


def _cmd_calibrate_operators(args) -> int:
    from ..models.operator_calibration import calibrate_operators

    ds = calibrate_operators(args.dataset, args.out, overwrite=args.overwrite)
    ops = ds.manifest.extra["operator_calibration"]["operators"]
    print(f"wrote {ds} to {args.out}; calibrated {len(ops)} operators: {', '.join(ops)}")
    return 0


def _cmd_label_reach_to_grasp(args) -> int:
    from ..importers.reach_to_grasp import label_reach_to_grasp

    ds = label_reach_to_grasp(args.dataset, args.onset_end, args.out, sized=args.sized, overwrite=args.overwrite)
    print(f"wrote {ds} to {args.out}; classes: {', '.join(ds.classes)}")
    return 0


# what `har train` prints (experiments.run_info.HEADLINE's test metrics; not imported: it brings in mlflow)
SUMMARY_METRICS = (
    ("test_accuracy_pct", "accuracy"),
    ("test_macro_f1_pct", "macro-F1"),
    ("test_auc_macro_pct", "AUC"),
    ("test_edit_pct", "Edit"),
    ("test_f1_50_pct", "F1@50"),
)


def format_summary(summary: dict[str, float]) -> str:
    """Headline test metrics, all in percent as logged (`_pct`): accuracy, macro-F1, AUC, Edit, F1@50."""
    parts = []
    for k, name in SUMMARY_METRICS:
        if k in summary:
            parts.append(f"{name} {summary[k]:.1f} %")
        elif f"{k}_mean" in summary:
            parts.append(f"{name} {summary[k + '_mean']:.1f} ± {summary.get(k + '_std', float('nan')):.1f} %")
    return "   ".join(parts)


def percent_points(value: float) -> str:
    """An accuracy drop (a fraction) as percentage points."""
    return f"{100 * value:.1f} pp"
