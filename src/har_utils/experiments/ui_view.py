"""The MLflow UI's default view of an experiment: its run table with the headline metrics as columns,
sorted by test accuracy, and a compare view of bar charts of those metrics.

MLflow keeps a person's table layout in the browser (localStorage) and starts an experiment it has
not seen on three columns (source, models, dataset) without a metric. Its own way to hand someone
a layout is a *saved view*: the view's state as the experiment tag ``mlflow.sharedViewState.<key>``,
listed under "Views" above the run table and opened by ``#/experiments/<id>/runs?viewStateShareKey=<key>``.
Every experiment har_utils logs to gets one under the key ``har`` (`experiment_view_tags`), and
`har train`/`har grid` print that link (`view_url`). MLflow 3.18 applies the view only while the URL
carries none of its search params (``orderByKey``, ``searchFilter``, ...) and, once applied, writes
them into the URL; so the link applies it when opened, but reloading that page afterwards shows the
browser's own layout again (tests/test_mlflow_ui.py opens the link as a fresh page load for that reason).

Which page an experiment opens on is not the experiment's to say in MLflow 3.18: the UI has one
global switch, "GenAI" (its default, landing on "Send your first trace") or "Model training",
taken from the URL's ``workflowType`` or else what the browser last chose. The experiment tag
``mlflow.experimentKind`` (set too, `mlflow_io.EXPERIMENT_KIND`) is what MLflow's own kind
inference writes and its experiment list shows, but this UI version does not route by it. So every
link printed here carries ``workflowType=machine_learning``.
"""

from __future__ import annotations

import json

from .run_info import HEADLINE

SHARE_KEY = "har"
ML_WORKFLOW = "workflowType=machine_learning"  # the UI's "Model training" switch, for this link
SHARED_VIEW_TAG = "mlflow.sharedViewState."
SECTION = "har-headline"  # the compare view's one chart section


def _metric(name: str) -> str:
    return f"metrics.`{name}`"


CREATED = "runDateAndNestInfo"  # the UI's id of its "Created" column (always shown)
# The run table's first columns left to right, with widths (px) that fit their headers: at 1920 px the
# headline metrics fit beside the names. MLflow applies widths only to columns listed in the order, and
# keeps its column groups (attributes, tags, metrics, params) together: the order moves whole groups.
COLUMN_LAYOUT = (
    ("attributes.`Run Name`", 170),
    (CREATED, 105),
    ("tags.`best_cell`", 150),
    ("attributes.`Dataset`", 170),  # wide enough to show "(SIMULATED)"
    *((_metric(key), round(7.2 * len(key)) + 20) for key, _ in HEADLINE),  # header font ~7.2 px a character
)


def view_state() -> dict:
    """The shared view's state: the run table's columns, their order, widths and sort; the compare
    view's charts."""
    charts = [
        {
            "uuid": f"har-{key}",
            "type": "BAR",
            "runsCountToCompare": 20,
            "metricSectionId": SECTION,
            "deleted": False,
            "isGenerated": False,
            "metricKey": key,
            "displayName": f"{label} [%] ({key})",
        }
        for key, label in HEADLINE
    ]
    return {
        "orderByKey": _metric("test_accuracy_pct"),
        "orderByAsc": False,
        "selectedColumns": [
            "attributes.`Dataset`",
            "tags.`best_cell`",
            *(_metric(key) for key, _ in HEADLINE),
            _metric("test_accuracy_pct_mean"),
            _metric("test_accuracy_pct_std"),
            "params.`model`",
            "params.`features`",
            "params.`split`",
            "attributes.`Models`",
        ],
        "compareRunCharts": charts,
        "compareRunSections": [
            {"uuid": SECTION, "name": "headline metrics [%]", "display": True, "isReordered": False}
        ],
        "columnOrder": [col for col, _ in COLUMN_LAYOUT],
        "columnWidths": dict(COLUMN_LAYOUT),
        "runsHiddenMode": "SHOW_ALL",
    }


VIEW_NAME = "har: headline metrics"
# a fixed time stamp (ms) keeps the tag's value the same on every run, so it is written once
CREATED_MS = 1_765_929_600_000


def experiment_view_tags() -> dict[str, str]:
    """The experiment tag that holds the view: MLflow 3.18's saved-view envelope (name, times, the state
    as a JSON string), which also lists it under the run table's "Views" menu by its name."""
    envelope = {
        "name": VIEW_NAME,
        "createdAt": CREATED_MS,
        "updatedAt": CREATED_MS,
        "state": json.dumps(view_state(), sort_keys=True),
    }
    return {SHARED_VIEW_TAG + SHARE_KEY: json.dumps(envelope, sort_keys=True)}


def view_url(base: str, experiment_id: str) -> str:
    """The link that opens `experiment_id`'s runs in that view, on a UI at `base` (no trailing /)."""
    return f"{base}/#/experiments/{experiment_id}/runs?{ML_WORKFLOW}&viewStateShareKey={SHARE_KEY}"


def experiments_url(base: str) -> str:
    """The UI's experiment list in its "Model training" mode (an experiment clicked there opens on its runs)."""
    return f"{base}/#/experiments?{ML_WORKFLOW}"
