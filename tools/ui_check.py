"""Check what a person looks at: the MLflow UI of a store (every table experiment and
its runs are there), the report page and the ``dvc plots`` page (their plots drawn).

Usage: python -m tools.ui_check [--port N] [--screenshot reports/figures/mlflow_ui.png]
           [--tracking-uri URI] [--expect EXPERIMENT=RUN,RUN ...] [--no-browser]
           [--no-dom] [--timeout S] [--window-size W,H] [--report out.json]
           [--no-mlflow] [--no-pages] [--report-page reports/index.html]
           [--plots-page dvc_plots/index.html]

Starts ``mlflow ui`` on 127.0.0.1 (a free port unless ``--port``) against the store
(default: the repo's ``mlflow.db``; an ``http://`` URI is checked as it is, without
starting anything), in its own process group, with
``MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false`` and ``--workers 1`` (about 0.5 GB), waits
for ``/health``, lists experiments and runs over the REST API, then with headless
Chromium writes

- ``<screenshot>``: the runs of all table experiments in one compare view,
- ``<stem>_home.png``: the home page (the first screen of ``make ui``), with its
  recent experiments,
- ``<stem>_experiments.png``: the experiment list,
- ``<stem>_<experiment>.png``: each table experiment's page as the README links it
  (``#/experiments/<id>?workflowType=machine_learning``),

and looks for every run name in the rendered DOM of its experiment page
(``chromium --dump-dom``). It also checks the first screen a user sees, in a fresh
browser profile (:func:`check_first_screen`): the experiment list shows each
experiment's description, each experiment has ``mlflow.experimentKind =
custom_model_development`` and its page is the runs table, not the GenAI trace page.
The server's process group is always killed at the end. Every screenshot must show
something (:func:`blank`).

Then the two offline pages (:func:`check_pages`, unless ``--no-pages``), opened from
``file://`` with every network lookup failing, in Chromium driven over the DevTools
protocol (:class:`tools.chromium.DevTools`), so that plots below the first screen
and plots drawn after the load are captured too:

- ``<stem>_report.png`` and ``<stem>_report_curves.png``: the first screen of
  reports/index.html and its training curves section. Each chart (``svg.curve``)
  with a line must draw it: at least :data:`MIN_MARKS` coloured pixels (:func:`marks`)
  in its own region;
- ``<stem>_dvc_plots.png``: the first screen of the ``dvc plots show`` page
  (``--plots-page``; by default ``dvc plots show`` is run first, writing
  dvc_plots/index.html). It must have loaded the vendored Vega (not the CDN,
  tools/plots/template.html), and each of its plots must be drawn, as above.

Expected runs: ``--expect`` (repeatable), else each setting of params.yaml as a run of
its table's experiment (``pipeline.settings.setting_experiment``).
Exit status: 0 all found; 1 an experiment, run or description is missing, a page
shows the wrong thing or a plot is blank; 2 cannot check (no chromium, no store, the
server did not come up, no page to check).
"""

from __future__ import annotations

import argparse
import html
import io
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import numpy as np
from PIL import Image

from stages.tracking.describe import KIND, KIND_TAG, NOTE_TAG
from stages.tracking.store import artifact_root, sqlite_path, tracking_uri
from tools.chromium import DevTools, DevToolsError

HOST = "127.0.0.1"
CHROMIUM_NAMES = ("chromium", "chromium-browser")
# --no-sandbox: needed as root and in most containers; it only loads our localhost UI.
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
    "--hide-scrollbars",
)  # fmt: skip


# MLflow 3.18 shows an experiment as GenAI (traces) or model training (runs) by the
# browser's workflow switch (localStorage ``mlflow.workflowType``, GenAI by default);
# this query parameter selects model training for the page it is on.
ML_WORKFLOW = "workflowType=machine_learning"
TRACE_PAGE_MARKERS = ("Send your first trace",)  # the GenAI onboarding page (3.18)


class CheckError(RuntimeError):
    """The check cannot run (exit status 2)."""


def find_chromium() -> str:
    """Path of the Chromium binary, or a CheckError saying how to install it."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    raise CheckError("chromium not installed: apt-get install chromium")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def _kill_group(proc: subprocess.Popen, grace_s: float = 15.0) -> None:
    """SIGTERM the process group led by ``proc`` (started with setsid), then SIGKILL."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            continue
        # the leader is gone; children of the group may still be shutting down
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and _group_alive(proc.pid):
            time.sleep(0.2)
        if not _group_alive(proc.pid):
            break


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


@dataclass
class MlflowServer:
    """``mlflow ui`` on 127.0.0.1 in its own process group; use as a context manager.

    With ``artifacts_destination`` it is ``mlflow server --serve-artifacts
    --artifacts-destination <it>`` instead, as a team server runs: clients send and
    fetch artifacts through the server (``mlflow-artifacts:/`` locations) and never
    see the destination.
    """

    tracking_uri: str
    port: int | None = None
    timeout_s: float = 90.0
    proc: subprocess.Popen | None = None
    log_path: Path | None = None
    artifacts_destination: str | None = None

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}"

    def __enter__(self) -> Self:
        self.port = self.port or free_port()
        mlflow_bin = Path(sys.executable).with_name("mlflow")
        cmd = (
            [str(mlflow_bin)]
            if mlflow_bin.exists()
            else [sys.executable, "-m", "mlflow"]
        )
        verb = "server" if self.artifacts_destination else "ui"
        cmd += [verb, "--host", HOST, "--port", str(self.port), "--workers", "1"]
        cmd += ["--backend-store-uri", self.tracking_uri]
        if self.artifacts_destination:
            cmd += ["--serve-artifacts"]
            cmd += ["--artifacts-destination", self.artifacts_destination]
        else:
            root = artifact_root(self.tracking_uri)
            if root:
                cmd += ["--default-artifact-root", root]
        env = dict(os.environ, MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false")
        env |= {"MLFLOW_DISABLE_TELEMETRY": "true", "DO_NOT_TRACK": "true"}
        fd, log = tempfile.mkstemp(prefix="mlflow-ui-", suffix=".log")
        self.log_path = Path(log)
        with os.fdopen(fd, "w") as out:
            self.proc = subprocess.Popen(
                cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                env=env, start_new_session=True,
            )  # fmt: skip
        try:
            self._wait_healthy()
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_healthy(self) -> None:
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise CheckError(
                    f"mlflow exited ({self.proc.returncode}):\n{self.log_tail()}"
                )
            try:
                with urllib.request.urlopen(f"{self.url}/health", timeout=5) as r:
                    if r.status == 200:
                        return
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(0.5)
        raise CheckError(
            f"{self.url}/health not OK after {self.timeout_s:.0f} s:\n{self.log_tail()}"
        )

    def log_tail(self, n: int = 20) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])

    def stop(self) -> None:
        if self.proc is not None:
            _kill_group(self.proc)
        if self.log_path is not None:
            self.log_path.unlink(missing_ok=True)

    def __exit__(self, *exc) -> None:
        self.stop()


def rest(base: str, endpoint: str, body: dict) -> dict:
    """POST ``body`` to ``<base>/api/2.0/mlflow/<endpoint>``; the JSON answer."""
    req = urllib.request.Request(
        f"{base}/api/2.0/mlflow/{endpoint}",
        data=json.dumps(body).encode(),
        headers={"Content-Type": "application/json"},
    )
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read() or b"{}")
    except urllib.error.HTTPError as e:
        raise CheckError(f"{endpoint}: HTTP {e.code}: {e.read()[:300]!r}") from None
    except (urllib.error.URLError, OSError) as e:
        raise CheckError(f"{endpoint}: {base} not reachable: {e}") from None


def _pages(base: str, endpoint: str, body: dict, key: str) -> Iterator[dict]:
    token = None
    while True:
        page = rest(base, endpoint, body | ({"page_token": token} if token else {}))
        yield from page.get(key, [])
        token = page.get("next_page_token")
        if not token:
            return


def list_store(base: str) -> dict[str, dict]:
    """Active experiments over REST: ``{name: {"id": id, "runs": [run names],
    "description": mlflow.note.content or "", "kind": mlflow.experimentKind or ""}}``."""
    out = {}
    body = {"max_results": 1000, "view_type": "ACTIVE_ONLY"}
    for exp in _pages(base, "experiments/search", body, "experiments"):
        tags = {t["key"]: t.get("value", "") for t in exp.get("tags", [])}
        body = {"experiment_ids": [exp["experiment_id"]], "max_results": 1000}
        runs = _pages(base, "runs/search", body, "runs")
        names = [r["info"].get("run_name", "") for r in runs]
        out[exp["name"]] = {
            "id": exp["experiment_id"],
            "runs": sorted(names),
            "description": tags.get(NOTE_TAG, ""),
            "kind": tags.get(KIND_TAG, ""),
        }
    return out


def experiment_url(base: str, exp_id: str) -> str:
    """An experiment's page as the README and ``make ui`` give it: with
    :data:`ML_WORKFLOW`, so that MLflow 3.18 opens it on its runs table."""
    return f"{base}/#/experiments/{exp_id}?{ML_WORKFLOW}"


def first_line(description: str) -> str:
    """The description's first line: what the experiment list shows."""
    return description.strip().splitlines()[0].strip() if description.strip() else ""


def trace_page(dom: str) -> bool:
    """The DOM is the GenAI "send your first trace" page, not a runs table."""
    return any(m in dom for m in TRACE_PAGE_MARKERS)


def check_first_screen(
    base: str,
    expected: dict[str, list[str]],
    store: dict[str, dict],
    chromium: Chromium,
) -> tuple[dict, list[str]]:
    """What a new user sees first, in a fresh browser profile.

    The home page (for the experiments it lists) and the experiment list must show
    each expected experiment with the first line of its description, and each experiment's page (:func:`experiment_url`) must be its
    runs table (its run names, not the trace page). Also records, without failing,
    where a plain link ``#/experiments/<id>`` lands: MLflow 3.18 routes it by the
    browser's GenAI / Model training switch (GenAI by default), not by the
    ``mlflow.experimentKind`` tag.

    Returns:
        (report, problems).
    """
    present = [e for e in sorted(expected) if e in store]
    report: dict = {"list": {}, "pages": {}}
    problems = []
    home = chromium.dom(f"{base}/")  # "Recent experiments": the newest few only
    listing = chromium.dom(f"{base}/#/experiments")
    report["home"] = {}
    for e in present:
        line = first_line(store[e].get("description", ""))
        text = html.escape(line, quote=False)
        shown = bool(line) and text in listing
        report["list"][e] = {"description": line, "shown": shown}
        if not line:
            problems.append(f"experiment {e!r} has no description")
        elif not shown:
            problems.append(f"experiment list: description of {e!r} not shown")
        if names_in_dom(home, [e]):
            report["home"][e] = {"shown": bool(line) and text in home}
            if line and not report["home"][e]["shown"]:
                problems.append(f"home page: description of {e!r} not shown")
        if store[e].get("kind") != KIND:
            problems.append(
                f"experiment {e!r}: {KIND_TAG} is "
                f"{store[e].get('kind') or 'unset'!r}, not {KIND!r}"
            )
    for e in present:
        dom = chromium.dom(experiment_url(base, store[e]["id"]))
        runs = [r for r in expected[e] if r in store[e]["runs"]]
        found = names_in_dom(dom, runs)
        page = "traces" if trace_page(dom) else "runs"
        report["pages"][e] = {"opens_on": page, "runs_found": found}
        if page != "runs" or set(found) != set(runs):
            lacking = ", ".join(sorted(set(runs) - set(found))) or "-"
            problems.append(
                f"experiment {e!r}: {experiment_url(base, store[e]['id'])} shows the "
                f"{page} page (runs not rendered: {lacking})"
            )
    if present:
        plain = chromium.dom(f"{base}/#/experiments/{store[present[0]]['id']}")
        report["plain_link"] = {
            "experiment": present[0],
            "opens_on": "traces" if trace_page(plain) else "runs",
        }
    return report, problems


def missing_runs(expected: dict[str, list[str]], store: dict[str, dict]) -> list[str]:
    """One line per expected experiment or run the store lacks."""
    problems = []
    for exp, runs in sorted(expected.items()):
        if exp not in store:
            problems.append(
                f"experiment {exp!r} missing (expected runs: {', '.join(runs)})"
            )
            continue
        lacking = [r for r in runs if r not in store[exp]["runs"]]
        if lacking:
            problems.append(f"experiment {exp!r}: runs missing: {', '.join(lacking)}")
    return problems


def expected_from_params(path: Path = Path("params.yaml")) -> dict[str, list[str]]:
    """Each setting of params.yaml as a run of its table's experiment."""
    from pipeline.config import ParamsError, load_params
    from pipeline.settings import setting_experiment

    try:
        settings = load_params(path).settings
    except (ParamsError, OSError) as e:
        raise CheckError(f"cannot read the expected runs from {path}: {e}") from None
    exp_of = setting_experiment()
    out: dict[str, list[str]] = {}
    for name in settings:
        if name in exp_of:
            out.setdefault(exp_of[name], []).append(name)
    return out


def parse_expect(items: list[str]) -> dict[str, list[str]]:
    """``["table3=cub_n1,cub_n14", ...]`` -> ``{"table3": ["cub_n1", "cub_n14"]}``."""
    out: dict[str, list[str]] = {}
    for item in items:
        exp, sep, runs = item.partition("=")
        if not sep or not exp:
            raise CheckError(f"--expect {item!r}: expected EXPERIMENT=RUN,RUN")
        out.setdefault(exp, []).extend(r for r in runs.split(",") if r)
    return out


@dataclass
class Chromium:
    """Headless Chromium, a throw-away profile; each call in its own process group."""

    binary: str
    window: str = "1400,900"
    budget_ms: int = 15000
    timeout_s: float = 90.0
    profile: str = field(
        default_factory=lambda: tempfile.mkdtemp(prefix="mcmr-chromium-")
    )

    def _run(
        self, url: str, *extra: str, budget_ms: int | None = None, window: str = ""
    ) -> str:
        cmd = [self.binary, *CHROMIUM_FLAGS, f"--user-data-dir={self.profile}"]
        cmd += [f"--virtual-time-budget={budget_ms or self.budget_ms}"]
        cmd += [f"--window-size={window or self.window}", *extra, url]
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            stdin=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
        )
        try:
            out, _ = proc.communicate(timeout=self.timeout_s)
        except subprocess.TimeoutExpired:
            raise CheckError(
                f"chromium took over {self.timeout_s:.0f} s on {url}"
            ) from None
        finally:
            _kill_group(proc, grace_s=5.0)
        return out

    def screenshot(self, url: str, png: Path) -> Path:
        png.parent.mkdir(parents=True, exist_ok=True)
        png.unlink(missing_ok=True)
        self._run(url, f"--screenshot={png.resolve()}")
        if not png.exists() or png.stat().st_size == 0:
            raise CheckError(f"chromium wrote no screenshot of {url}")
        return png

    def dom(self, url: str, budget_ms: int | None = None) -> str:
        """The DOM after the SPA ran, in a tall window: the run table is virtualised,
        so only rows inside the window are in the DOM."""
        width = self.window.split(",")[0]
        return self._run(url, "--dump-dom", budget_ms=budget_ms, window=f"{width},4000")

    def close(self) -> None:
        shutil.rmtree(self.profile, ignore_errors=True)


def names_in_dom(dom: str, names: list[str]) -> list[str]:
    """The names that appear as a whole text node (``>name<``) in the DOM."""
    return [n for n in names if f">{html.escape(n, quote=False)}<" in dom]


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def check_ui(
    base: str,
    expected: dict[str, list[str]],
    screenshot: Path | None,
    chromium: Chromium | None,
    dom: bool = True,
) -> dict:
    """List the store over REST, screenshot and read the DOM; a JSON-able report."""
    store = list_store(base)
    problems = missing_runs(expected, store)
    report = {"url": base, "store": store, "expected": expected}
    report |= {"screenshots": [], "dom": {}}
    present = [e for e in sorted(expected) if e in store]
    ids = sorted(store[e]["id"] for e in present)
    query = urllib.parse.quote(json.dumps(ids, separators=(",", ":")))
    compare_url = f"{base}/#/compare-experiments/s?experiments={query}"

    def runs_url(e: str) -> str:
        return experiment_url(base, store[e]["id"])

    if chromium is not None and screenshot is not None:
        stem = screenshot.with_suffix("")
        pages = [(screenshot, compare_url)] if present else []
        pages.append((Path(f"{stem}_home.png"), f"{base}/"))
        pages.append((Path(f"{stem}_experiments.png"), f"{base}/#/experiments"))
        pages += [(Path(f"{stem}_{_slug(e)}.png"), runs_url(e)) for e in present]
        for png, url in pages:
            report["screenshots"].append(str(chromium.screenshot(url, png)))
            if blank(png):
                problems.append(f"{png}: the screenshot of {url} is blank")
    if chromium is not None and dom:
        first, more = check_first_screen(base, expected, store, chromium)
        report["first_screen"] = first
        problems += more
    if chromium is not None and dom and present:
        want = {e: [r for r in expected[e] if r in store[e]["runs"]] for e in present}
        names = sorted({r for runs in want.values() for r in runs})
        rendered = set(names_in_dom(chromium.dom(compare_url), names))
        for e in present:
            if not set(want[e]) <= rendered:  # a slow SPA or a long table: own page
                slow = chromium.dom(runs_url(e), budget_ms=3 * chromium.budget_ms)
                rendered |= set(names_in_dom(slow, want[e]))
            lacking = [r for r in want[e] if r not in rendered]
            report["dom"][e] = {"found": sorted(set(want[e]) - set(lacking))}
            report["dom"][e]["missing"] = lacking
            if lacking:
                lacking_s = ", ".join(lacking)
                problems.append(
                    f"experiment {e!r}: runs not rendered in UI: {lacking_s}"
                )
    report["problems"] = problems
    return report


# ----------------------------------------------------------------- the offline pages

MIN_MARKS = 30  # coloured pixels a drawn plot has at least (a line: hundreds)


def _rgb(png: Path | bytes) -> np.ndarray:
    """(H, W, 3) uint8 pixels of a PNG file or its bytes."""
    src = png if isinstance(png, Path) else io.BytesIO(png)
    with Image.open(src) as im:
        return np.asarray(im.convert("RGB"))


def marks(png: Path | bytes) -> int:
    """Number of coloured pixels in a screenshot: lines, dots and bars of a plot.

    A pixel counts when its channels differ by at least 60 (saturated): the plots'
    lines are, while white backgrounds, grey axes, grid lines and text are not.
    """
    rgb = _rgb(png).astype(np.int16)
    return int(((rgb.max(-1) - rgb.min(-1)) >= 60).sum())


def blank(png: Path | bytes) -> bool:
    """Whether a screenshot shows (next to) nothing: under 0.5 % of its pixels
    differ from its most common colour, or it has fewer than 20 colours."""
    rgb = _rgb(png)
    flat = rgb.reshape(-1, 3)
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    return len(colours) < 20 or 1 - counts.max() / len(flat) < 0.005


def check_report_page(dt: DevTools, page: Path, stem: Path) -> tuple[dict, list[str]]:
    """reports/index.html: its first screen, and each training-curve chart drawn.

    Returns:
        (report, problems): the screenshots, and per chart (``svg.curve``, in page
        order) its title, number of lines and coloured pixels.
    """
    dt.goto(page.resolve().as_uri())
    report: dict = {"page": str(page), "screenshots": [], "charts": []}
    problems = []
    first = dt.screenshot(Path(f"{stem}_report.png"))
    report["screenshots"].append(str(first))
    if blank(first):
        problems.append(f"{page}: the first screen is blank")
    charts = dt.evaluate(
        "Array.from(document.querySelectorAll('svg.curve'), e => "
        "[e.getAttribute('aria-label'), e.closest('article') ? "
        "e.closest('article').id : '', e.querySelectorAll('polyline.line').length])"
    )
    if not charts:
        problems.append(f"{page}: no training curves (svg.curve)")
        return report, problems
    section = dt.boxes("#curves")
    if section:
        shot = dt.screenshot(Path(f"{stem}_report_curves.png"), section[0])
        report["screenshots"].append(str(shot))
    with tempfile.TemporaryDirectory(prefix="ui-check-") as tmp:
        for i, ((title, group, lines), box) in enumerate(
            zip(charts, dt.boxes("svg.curve"))
        ):
            n = marks(dt.screenshot(Path(tmp) / f"{i}.png", box))
            report["charts"].append(
                {"table": group.removeprefix("c-"), "title": title, "lines": lines}
                | {"marks": n}
            )
            if lines and n < MIN_MARKS:
                problems.append(
                    f"{page}: chart {title!r} of {group.removeprefix('c-')} has "
                    f"{lines} line{'s' * (lines != 1)} but draws {n} coloured pixels "
                    "(blank plot)"
                )
    return report, problems


def vega_plots(text: str) -> list[tuple[str, bool]]:
    """(element id, has data) of each ``vegaEmbed`` call of a ``dvc plots`` page, in
    page order; DVC writes ``var spec = {};`` for a plot file without rows."""
    calls = re.findall(r"var spec = (.*);\s*vegaEmbed\('#([^']+)'", text)
    return [(target, spec.strip() != "{}") for spec, target in calls]


def vega_source(classes: str | None) -> str:
    """Where the plots page got Vega, from the classes its loader sets on ``<html>``
    (tools/plots/template.html): ``vendored``, ``cdn`` or ``none`` (failed)."""
    names = (classes or "").split()
    if "no-vega" in names:
        return "none"
    if "vega-vendored" in names:
        return "vendored"
    return "cdn" if "vega-cdn" in names else "none"


def check_plots_page(
    dt: DevTools, page: Path, stem: Path, timeout_s: float = 60.0
) -> tuple[dict, list[str]]:
    """The ``dvc plots`` page: the vendored Vega loaded, and each plot drawn.

    A plot of a file without rows (an alias setting's empty log) has nothing to
    draw and is listed as empty.

    Returns:
        (report, problems): the screenshot, how Vega was loaded (:func:`vega_source`),
        the empty plots, and per other plot its coloured pixels.
    """
    plots = vega_plots(page.read_text(encoding="utf8"))
    want = [target for target, has_data in plots if has_data]
    dt.goto(page.resolve().as_uri())
    report: dict = {"page": str(page), "screenshots": [], "marks": {}}
    report["empty"] = [target for target, has_data in plots if not has_data]
    problems = []
    report["vega"] = vega_source(dt.evaluate("document.documentElement.className"))
    if report["vega"] != "vendored":
        problems.append(
            f"{page}: Vega is not loaded from reports/vendor/vega/ (it is "
            f"{report['vega']!r}): run `make viewer`, and `dvc plots show` from the "
            "repository root with .dvc/config's plots.html_template"
        )
    if not want:
        problems.append(f"{page}: no plot with data")

    def selector(target: str) -> str:
        return ", ".join(f'[id="{target}"] {m}' for m in ("canvas.marks", "svg.marks"))

    drawn = " && ".join(
        f"document.querySelector({json.dumps(selector(t))})" for t in want
    )
    try:
        dt.wait_for(f"!!({drawn or 'true'})", timeout_s)
    except DevToolsError:
        pass  # each missing plot is named below
    time.sleep(0.5)  # Vega paints a canvas just after adding it
    shot = dt.screenshot(Path(f"{stem}_dvc_plots.png"))
    report["screenshots"].append(str(shot))
    if blank(shot):
        problems.append(f"{page}: the first screen is blank")
    with tempfile.TemporaryDirectory(prefix="ui-check-") as tmp:
        for target in want:
            boxes = [b for b in dt.boxes(selector(target)) if b[2] * b[3] > 0]
            if not boxes:
                report["marks"][target] = 0
                problems.append(f"{page}: plot {target} is not drawn")
                continue
            n = marks(dt.screenshot(Path(tmp) / "plot.png", boxes[0]))
            report["marks"][target] = n
            if n < MIN_MARKS:
                problems.append(
                    f"{page}: plot {target} draws {n} coloured pixels (blank plot)"
                )
    return report, problems


def dvc_plots_show(out: Path = Path("dvc_plots")) -> Path:
    """Run ``dvc plots show`` here (the repository root); the page it writes."""
    dvc = Path(sys.executable).with_name("dvc")
    cmd = [str(dvc)] if dvc.exists() else [sys.executable, "-m", "dvc"]
    got = subprocess.run(
        [*cmd, "plots", "show", "-o", str(out)], capture_output=True, text=True
    )
    page = out / "index.html"
    if got.returncode != 0 or not page.is_file():
        raise CheckError(f"dvc plots show failed:\n{got.stdout}{got.stderr}")
    return page


def check_pages(
    report_page: Path | None,
    plots_page: Path | None,
    stem: Path,
    window: tuple[int, int] = (1400, 900),
) -> dict:
    """:func:`check_report_page` and :func:`check_plots_page` (either may be None)
    in one offline browser; a JSON-able report with its ``problems``."""
    out: dict = {"problems": []}
    try:
        with DevTools(window, offline=True, timeout_s=120.0) as dt:
            if report_page is not None:
                if not report_page.is_file():
                    raise CheckError(f"no report page {report_page}: dvc repro report")
                out["report_page"], more = check_report_page(dt, report_page, stem)
                out["problems"] += more
            if plots_page is not None:
                out["plots_page"], more = check_plots_page(dt, plots_page, stem)
                out["problems"] += more
    except (DevToolsError, FileNotFoundError) as e:
        raise CheckError(f"cannot check the pages: {e}") from None
    return out


def _args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m tools.ui_check", description=__doc__.split("\n")[0]
    )
    p.add_argument("--port", type=int, help="port for mlflow ui (default: a free one)")
    p.add_argument(
        "--screenshot", type=Path, default=Path("reports/figures/mlflow_ui.png")
    )
    p.add_argument(
        "--tracking-uri", help="store (default: MLFLOW_TRACKING_URI or repo mlflow.db)"
    )
    p.add_argument(
        "--expect", action="append", default=[], metavar="EXPERIMENT=RUN,RUN"
    )
    p.add_argument("--no-browser", action="store_true", help="REST checks only")
    p.add_argument("--no-dom", action="store_true", help="screenshots, no DOM check")
    p.add_argument("--timeout", type=float, default=90.0, help="server start limit (s)")
    p.add_argument("--window-size", default="1400,900")
    p.add_argument("--report", type=Path, help="write the findings as JSON")
    p.add_argument("--no-mlflow", action="store_true", help="the pages only")
    p.add_argument("--no-pages", action="store_true", help="the MLflow UI only")
    p.add_argument("--report-page", type=Path, default=Path("reports/index.html"))
    p.add_argument(
        "--plots-page",
        type=Path,
        help="the dvc plots page (default: run `dvc plots show`, dvc_plots/index.html)",
    )
    return p.parse_args(argv)


def _raise_exit(signum, frame):  # SIGTERM -> SystemExit, so the server is killed too
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    uri = a.tracking_uri or tracking_uri()
    chromium = None
    report: dict = {"screenshots": [], "problems": [], "store": {}}
    expected: dict[str, list[str]] = {}
    try:
        if not a.no_browser:
            chromium = Chromium(find_chromium(), window=a.window_size)
        if not a.no_mlflow:
            expected = parse_expect(a.expect) if a.expect else expected_from_params()
            report = _check_mlflow(a, uri, expected, chromium)
        if chromium is not None and not a.no_pages:
            plots_page = a.plots_page or dvc_plots_show()
            width, height = (int(v) for v in a.window_size.split(","))
            pages = check_pages(
                a.report_page, plots_page, a.screenshot.with_suffix(""), (width, height)
            )
            report["pages"] = pages
            report["problems"] += pages["problems"]
            for page in ("report_page", "plots_page"):
                report["screenshots"] += pages.get(page, {}).get("screenshots", [])
    except CheckError as e:
        print(f"ui_check: error: {e}", file=sys.stderr)
        return 2
    finally:
        if chromium is not None:
            chromium.close()
    for exp in sorted(expected):
        runs = report["store"].get(exp, {}).get("runs")
        print(f"{exp}: {'missing' if runs is None else ', '.join(runs) or '(no runs)'}")
    for png in report["screenshots"]:
        print(f"screenshot: {png}")
    if a.report is not None:
        a.report.parent.mkdir(parents=True, exist_ok=True)
        a.report.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
    for problem in report["problems"]:
        print(f"ui_check: {problem}", file=sys.stderr)
    if report["problems"]:
        return 1
    n = sum(len(r) for r in expected.values())
    checked = [] if a.no_mlflow else [f"{len(expected)} experiments and {n} runs found"]
    checked += ["the pages' plots drawn"] if "pages" in report else []
    print(f"ui_check: ok, {'; '.join(checked) or 'nothing checked'}")
    return 0


def _check_mlflow(
    a: argparse.Namespace,
    uri: str,
    expected: dict[str, list[str]],
    chromium: Chromium | None,
) -> dict:
    """The MLflow part of :func:`main`: the store through ``mlflow ui`` (or the
    server at an ``http://`` URI); :func:`check_ui`'s report."""
    db = sqlite_path(uri)
    if db is not None and not db.exists():
        raise CheckError(f"no MLflow store at {db}: run the pipeline first (dvc repro)")
    previous = signal.signal(signal.SIGTERM, _raise_exit)
    try:
        if uri.startswith(("http://", "https://")):
            return check_ui(
                uri.rstrip("/"), expected, a.screenshot, chromium, not a.no_dom
            )
        with MlflowServer(uri, a.port, a.timeout) as server:
            print(f"mlflow ui on {server.url} (pid {server.proc.pid}) for {uri}")
            report = check_ui(
                server.url, expected, a.screenshot, chromium, not a.no_dom
            )
            report["server_pid"] = server.proc.pid
            return report
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    raise SystemExit(main())
