"""Screenshots of the MLflow UI on a tiny grid, taken in a real headless Chromium.

    PYTHONPATH=src .venv/bin/python docs/mlflow_screenshots.py
    # writes docs/mlflow_runs.png (run table), docs/mlflow_compare.png (compare view), docs/mlflow_run.png

It simulates a small ECH dataset, runs the `smoke` grid on it (1 epoch) into a private SQLite store,
starts `mlflow ui` on that store as `make ui` does (127.0.0.1, a free port) and drives Chromium through
the Chrome DevTools protocol over a websocket (websocket-client, already in environment.lock; no
chromedriver or selenium). It opens the experiment as a person does (no saved browser state), then in
the project's default view (the link `har train`/`har grid` print; experiments/ui_view.py).
tests/test_mlflow_ui.py runs the same functions and checks what the rendered pages show.
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import websocket

DOCS = Path(__file__).resolve().parent
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
# Headless and quiet: no GPU, no network of its own (updates, sync, QUIC), a fresh profile per run.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
    "--remote-debugging-port=0",
)
PROJECT = DOCS.parent


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome binary ($HAR_CHROMIUM first), None when there is none."""
    if os.environ.get("HAR_CHROMIUM"):
        return shutil.which(os.environ["HAR_CHROMIUM"])
    return next((p for p in map(shutil.which, CHROMIUM_NAMES) if p), None)


def _wait_http(url: str, timeout: float, proc: subprocess.Popen, what: str, log: Path) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(
                f"{what} exited with code {proc.returncode}; its log {log}:\n" + log.read_text(errors="replace")[-2000:]
            )
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.3)
    raise TimeoutError(
        f"{what} did not answer {url} within {timeout:.0f} s; its log {log}:\n"
        + log.read_text(errors="replace")[-2000:]
    )


@contextlib.contextmanager
def mlflow_ui(mlruns: Path, timeout: float = 90.0) -> Iterator[str]:
    """`mlflow ui` of this venv on `mlruns`/mlflow.db (artifacts in `mlruns`/artifacts) at 127.0.0.1:<free
    port>; yields its URL and stops it afterwards."""
    from har_utils.experiments.server import free_port  # the team server's helper: a free loopback port

    db = Path(mlruns) / "mlflow.db"
    if not db.is_file():
        raise FileNotFoundError(f"{db}: no MLflow store there (run a grid into it first)")
    from har_utils.experiments.mlflow_io import UI_ENV

    mlflow_bin = Path(sys.executable).with_name("mlflow")
    port = free_port()
    log = Path(mlruns) / "mlflow-ui.log"
    cmd = [
        *UI_ENV.split(),  # as `make ui` and the README start it: one worker, no job runner
        str(mlflow_bin),
        "ui",
        "--backend-store-uri",
        f"sqlite:///{db}",
        "--default-artifact-root",
        (Path(mlruns) / "artifacts").as_uri(),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--workers",
        "1",
    ]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_http(f"{url}/health", timeout, proc, "mlflow ui", log)
        yield url
    finally:
        _stop(proc)


def _stop(proc: subprocess.Popen) -> None:
    """End `proc` and its children (mlflow ui forks uvicorn/gunicorn; Chromium its renderers): its own
    process group, started with start_new_session."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, 15)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, 9)
            proc.wait(10)


class Browser:
    """One headless Chromium page driven over the DevTools protocol."""

    def __init__(self, chromium: str, width: int = 1920, height: int = 1000, timeout: float = 30.0):
        self.width, self.height = width, height
        self._ids = itertools.count(1)
        self.profile = Path(tempfile.mkdtemp(prefix="har-chromium-"))
        self.log = self.profile / "chromium.log"
        with open(self.log, "wb") as out:
            self.proc = subprocess.Popen(
                [
                    chromium,
                    *CHROMIUM_FLAGS,
                    f"--user-data-dir={self.profile}",
                    f"--window-size={width},{height}",
                    "about:blank",
                ],
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        try:
            port = self._devtools_port(timeout)
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                page = next(t for t in json.load(r) if t["type"] == "page")
            # no Origin header: Chromium refuses DevTools websockets from origins it was not told to allow
            self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=timeout, suppress_origin=True)
            self.call("Page.enable")
            self.call(
                "Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False
            )
        except BaseException:
            self.close()
            raise

    def _devtools_port(self, timeout: float) -> int:
        marker = self.profile / "DevToolsActivePort"  # Chromium writes its chosen port here
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"chromium exited with code {self.proc.returncode}: " + self.log.read_text(errors="replace")[-2000:]
                )
            if marker.is_file() and marker.read_text().strip():
                return int(marker.read_text().split()[0])
            time.sleep(0.1)
        raise TimeoutError(f"chromium wrote no DevToolsActivePort within {timeout:.0f} s ({self.log})")

    def call(self, method: str, **params):
        """Send one DevTools command and return its result (events that arrive meanwhile are dropped)."""
        msg_id = next(self._ids)
        self.ws.send(json.dumps({"id": msg_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == msg_id:
                if "error" in msg:
                    raise RuntimeError(f"DevTools {method}: {msg['error']}")
                return msg["result"]

    def evaluate(self, expression: str):
        res = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in res:
            raise RuntimeError(
                f"page script failed: {res['exceptionDetails'].get('exception', {}).get('description')}\n{expression}"
            )
        return res["result"].get("value")

    def goto(self, url: str) -> None:
        """Navigate; a URL that differs from the current one only after '#' stays in the same document
        (the UI's router sees a new location, the page is not loaded again)."""
        self.call("Page.navigate", url=url)

    def open_fresh(self, url: str, timeout: float = 10.0) -> None:
        """Load `url` as a new document (as a link opened from elsewhere does): via about:blank, so a
        hash-only difference cannot make it a same-document navigation."""
        self.goto("about:blank")
        deadline = time.monotonic() + timeout
        while self.evaluate("location.href") != "about:blank":
            if time.monotonic() > deadline:
                raise TimeoutError(f"chromium did not leave {self.evaluate('location.href')} within {timeout:.0f} s")
            time.sleep(0.1)
        self.goto(url)

    def text(self) -> str:
        return self.evaluate("document.body ? document.body.innerText : ''") or ""

    def wait_for_text(self, needles: tuple[str, ...] | list[str], timeout: float = 60.0, what: str = "") -> str:
        """Poll until the page's visible text holds every needle (the React UI renders asynchronously);
        returns that text. The timeout error names what is missing and shows what the page says."""
        deadline = time.monotonic() + timeout
        while True:
            text = self.text()
            missing = [n for n in needles if n not in text]
            if not missing:
                return text
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"{what or 'page'}: {missing} not shown within {timeout:.0f} s; the page says:\n{text[:3000]}"
                )
            time.sleep(0.5)

    def screenshot(self, path: Path) -> Path:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.ws.close()
        _stop(self.proc)
        shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# The run table as shown: its header cells' column ids left to right, those wholly inside the window;
# its rows as {column id: cell text}. ag-grid's DOM order is not the order on screen, positions are.
HEADERS_JS = """[...document.querySelectorAll('.ag-header-cell[col-id]')]
  .map(e => [e.getAttribute('col-id'), e.getBoundingClientRect()])
  .filter(([, r]) => r.width > 0 && r.left >= 0 && r.right <= window.innerWidth)
  .sort((a, b) => a[1].left - b[1].left).map(([id]) => id)"""
ROWS_JS = """(() => {
  const rows = {};
  for (const cell of document.querySelectorAll('.ag-row .ag-cell[col-id]')) {
    const row = cell.closest('.ag-row').getAttribute('row-index');
    (rows[row] = rows[row] || {})[cell.getAttribute('col-id')] = cell.innerText.trim();
  }
  return Object.values(rows);
})()"""


@dataclass
class Pages:
    """What the rendered pages showed (visible text, the landing URL, the run table's visible column ids
    left to right and its rows' cells by column id) and where their screenshots went."""

    landing_url: str
    landing_text: str
    runs_text: str
    compare_text: str
    run_text: str
    runs_png: Path
    compare_png: Path
    run_png: Path
    headers: list[str]
    rows: list[dict[str, str]]


def capture(
    ui_url: str,
    experiment_id: str,
    parent_run_id: str,
    parent_name: str,
    cell_names: list[str],
    report_text: str,
    runs_png: Path,
    compare_png: Path,
    run_png: Path,
    chromium: str,
    timeout: float = 180.0,
) -> Pages:
    """Open the experiment as a person would (fresh browser, its plain link) and note where MLflow lands;
    then its runs in the default view with the grid parent expanded (its cells are child runs), its
    compare view, and the parent's run page; save the three screenshots."""
    from har_utils.experiments.run_info import HEADLINE
    from har_utils.experiments.ui_view import ML_WORKFLOW, VIEW_NAME, view_url

    with Browser(chromium) as b:
        b.goto(f"{ui_url}/health")  # a page of the UI's origin, whose localStorage the UI reads
        time.sleep(1)
        b.evaluate(  # the assistant panel is MLflow's LLM chat: closed, it covers the table otherwise
            "localStorage.setItem('mlflow.assistant.panelOpen_v1', 'false');"
            "localStorage.setItem('mlflow.assistant.fab.autoOpenedOnFirstLoad_v1', 'true');"
        )
        # the experiment's link in the UI's "Model training" mode (README; the GenAI default lands on
        # "Send your first trace" whatever the experiment holds)
        b.goto(f"{ui_url}/#/experiments/{experiment_id}?{ML_WORKFLOW}")
        landing_text = b.wait_for_text(["Run Name", parent_name], timeout, "the experiment's first page")
        landing_url = b.evaluate("location.href")
        # the printed link opened as a new page load, as from a terminal, by a browser that has been
        # here before. Not a reload of the link once applied: the UI applies a saved view only to a URL
        # without search params (orderByKey, ...), and applying it writes them there (ui_view.py).
        b.open_fresh(view_url(ui_url, experiment_id))
        b.wait_for_text(["Run Name", parent_name, VIEW_NAME, "Sort: test_accuracy_pct"], timeout, "the default view")
        # a grid's cells are its parent's child runs; where MLflow folds them under it (it does when sorted
        # by time; sorted by a metric it lists them beside it), unfold them as a person clicks the "+"
        b.evaluate(
            "[...document.querySelectorAll('.ag-row [aria-label]')]"
            ".filter(e => /^expand/i.test(e.getAttribute('aria-label'))).forEach(e => e.click())"
        )
        runs_text = b.wait_for_text([*cell_names, *(k for k, _ in HEADLINE[:3])], timeout, "the grid's cells")
        time.sleep(1)  # let the last cells paint (text is in the DOM a frame before the pixels)
        headers, rows = b.evaluate(HEADERS_JS), b.evaluate(ROWS_JS)
        b.screenshot(runs_png)
        b.open_fresh(view_url(ui_url, experiment_id) + "&compareRunsMode=CHART")
        compare_text = b.wait_for_text(
            [VIEW_NAME, "headline metrics [%]", *(k for k, _ in HEADLINE[:3])], timeout, "the compare view"
        )
        time.sleep(3)  # the charts draw after their titles
        b.screenshot(compare_png)
        b.goto(f"{ui_url}/#/experiments/{experiment_id}/runs/{parent_run_id}?{ML_WORKFLOW}")
        run_text = b.wait_for_text(["Description", report_text], timeout, "grid parent's run page")
        time.sleep(1)
        b.screenshot(run_png)
    return Pages(
        landing_url,
        landing_text,
        runs_text,
        compare_text,
        run_text,
        Path(runs_png),
        Path(compare_png),
        Path(run_png),
        headers,
        rows,
    )


def run_tiny_grid(work: Path, grid: str = "smoke"):
    """Simulate a small ECH dataset in `work` and run `grid` on it (1 epoch) into the MLflow store that
    HAR_MLRUNS points at; returns the GridResult. Models are not logged: the UI pages shown here do not
    depend on them and it keeps the run short."""
    from har_utils.experiments.grid import run_grid
    from har_utils.sim.simulator import write_synthetic_dataset

    ds = write_synthetic_dataset("ech", Path(work) / "tiny_ech", seed=1, runs_per_operator=3, scale=0.3, overwrite=True)
    return run_grid(
        ds.path,
        grid=grid,
        profile="quick",
        overrides={"epochs": 1},
        experiment="har-ech-ui",
        report_dir=Path(work) / "reports",
        log_model=False,
        echo=lambda *a: None,
    )


def screenshots(result, mlruns: Path, runs_png: Path, compare_png: Path, run_png: Path, chromium: str) -> Pages:
    """Start `mlflow ui` on `mlruns` and capture the grid `result`'s pages."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient()
    exp = client.get_experiment_by_name(result.experiment)
    cells = [client.get_run(o.run_id).info.run_name for o in result.outcomes]
    with mlflow_ui(mlruns) as url:
        return capture(
            url,
            exp.experiment_id,
            result.parent_run_id,
            client.get_run(result.parent_run_id).info.run_name,
            cells,
            f"markdown: {result.report['markdown']}",
            runs_png,
            compare_png,
            run_png,
            chromium,
        )


def main() -> int:
    chromium = find_chromium()
    if chromium is None:
        print("no chromium on PATH: apt-get install -y chromium (or `make browser` as root)", file=sys.stderr)
        return 1
    os.environ.pop("MLFLOW_TRACKING_URI", None)  # always a private store, never the team server
    with tempfile.TemporaryDirectory(prefix="har-ui-") as tmp:
        os.environ["HAR_MLRUNS"] = str(Path(tmp) / "mlruns")
        result = run_tiny_grid(Path(tmp))
        if result.failures:
            print(f"grid cells failed: {[o.cell.name for o in result.failures]}", file=sys.stderr)
            return 1
        pngs = (DOCS / "mlflow_runs.png", DOCS / "mlflow_compare.png", DOCS / "mlflow_run.png")
        pages = screenshots(result, Path(tmp) / "mlruns", *pngs, chromium)
    print(f"wrote {pages.runs_png}, {pages.compare_png} and {pages.run_png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
