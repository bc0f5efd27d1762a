"""tools.ui_check end to end: a tmp store seen through ``mlflow ui`` and Chromium, and
the offline pages (a report page with training curves, a ``dvc plots`` page) with
their plots drawn, or blank.

Needs Debian's ``chromium`` (CI: ``apt-get install -y --no-install-recommends
chromium``); skipped without it. One server start (<= 90 s) for the whole module,
always stopped by ui_check itself.
"""

import dataclasses
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.config import load_params
from pipeline.reports import write_report_page
from stages.tracking import describe, runs
from tools import ui_check
from tools.chromium import DevTools
from tools.vendor_viewer import PLOTS

ROOT = Path(__file__).resolve().parents[2]
needs_chromium = pytest.mark.skipif(
    not any(shutil.which(n) for n in ui_check.CHROMIUM_NAMES),
    reason="chromium not installed (CI: apt-get install -y --no-install-recommends chromium)",
)
VEGA = all((PLOTS.out / Path(f).name).is_file() for _, f in PLOTS.files)

EXPECTED = {"table3": ["cub_n1", "cub_n14"], "table4": ["aerocar_n1", "aerocar_n2"]}
CAPTIONS = {"table3_cub": "Mask IoU on CUB.", "table4_meanshapes": "1 vs N on P3D."}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A tmp SQLite store with table experiments and setting runs (train + evaluate)."""
    pytest.importorskip("mlflow")
    root = tmp_path_factory.mktemp("ui_store")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        mp.delenv("MCMR_ARTIFACT_ROOT", raising=False)
        mp.delenv("MLFLOW_RUN_ID", raising=False)
        for exp, names in EXPECTED.items():
            for name in names:
                with runs.stage_run(
                    exp, name, f"train@{name}", "0123abcd", setting=name
                ) as m:
                    m.log_params({"setting": name})
                    m.log_metric("loss", 0.5, step=0)
                    ref = runs.active_run_ref()
                with runs.stage_run(
                    exp,
                    name,
                    f"evaluate@{name}",
                    "0123abcd",
                    setting=name,
                    run_id=ref["run_id"],
                ) as m:
                    m.log_metric("mask_iou_pred_cam", 0.6)
        describe.describe_experiments(CAPTIONS, {"cub_n1": "one meanshape"})
        import mlflow

        mlflow.set_tracking_uri(None)
    return uri


def _expect_args(expected: dict) -> list[str]:
    return [a for e, r in expected.items() for a in ("--expect", f"{e}={','.join(r)}")]


def test_missing_runs_message():
    store = {"table3": {"id": "1", "runs": ["cub_n1"]}}
    problems = ui_check.missing_runs(
        {"table3": ["cub_n1", "cub_n14"], "table4": ["aerocar_n1"]}, store
    )
    assert problems == [
        "experiment 'table3': runs missing: cub_n14",
        "experiment 'table4' missing (expected runs: aerocar_n1)",
    ]
    assert ui_check.missing_runs({"table3": ["cub_n1"]}, store) == []


def test_names_in_dom_whole_text_nodes():
    dom = '<a href="#/x"><span class="c">cub_n14</span></a>'
    assert ui_check.names_in_dom(dom, ["cub_n1", "cub_n14"]) == ["cub_n14"]


def test_parse_expect():
    got = ui_check.parse_expect(["table3=cub_n1,cub_n14", "table4=aerocar_n1"])
    assert got == {"table3": ["cub_n1", "cub_n14"], "table4": ["aerocar_n1"]}
    with pytest.raises(ui_check.CheckError, match="EXPERIMENT=RUN"):
        ui_check.parse_expect(["table3"])


class FakeChromium:
    """Answers ``dom(url)`` from a table of URL fragments (the last match wins)."""

    def __init__(self, pages: dict[str, str]):
        self.pages, self.seen = pages, []

    def dom(self, url: str, budget_ms: int | None = None) -> str:
        self.seen.append(url)
        hits = [dom for frag, dom in self.pages.items() if url.endswith(frag)]
        return hits[-1] if hits else ""


STORE = {
    "table3": {
        "id": "1",
        "runs": ["cub_n1"],
        "description": "Paper table table3_cub: Mask IoU & more.\n\nRows ...",
        "kind": describe.KIND,
    }
}
RUNS_DOM = '<div><a href="#/experiments/1/runs/x"><span>cub_n1</span></a></div>'
LIST_DOM = "<td>table3</td><td>Paper table table3_cub: Mask IoU &amp; more.</td>"


def test_first_screen_ok():
    chromium = FakeChromium(
        {
            "/": LIST_DOM,
            "/#/experiments": LIST_DOM,
            f"?{ui_check.ML_WORKFLOW}": RUNS_DOM,
            "/#/experiments/1": "<h1>Send your first trace to MLflow</h1>",
        }
    )
    base = "http://h:1"
    report, problems = ui_check.check_first_screen(
        base, {"table3": ["cub_n1"]}, STORE, chromium
    )
    assert problems == []
    assert report["list"]["table3"]["shown"] and report["home"]["table3"]["shown"]
    assert report["pages"]["table3"] == {"opens_on": "runs", "runs_found": ["cub_n1"]}
    assert report["plain_link"] == {"experiment": "table3", "opens_on": "traces"}
    assert f"{base}/#/experiments/1?workflowType=machine_learning" in chromium.seen


def test_first_screen_problems_are_named():
    """No description, the wrong kind, and an experiment page that is the GenAI
    trace page are each reported."""
    store = {
        "table3": STORE["table3"] | {"description": "", "kind": "genai_development"}
    }
    chromium = FakeChromium(
        {"/#/experiments": "<td>table3</td>", "/#/experiments/1": "", "": ""}
    )
    chromium.pages[f"?{ui_check.ML_WORKFLOW}"] = "Send your first trace"
    _, problems = ui_check.check_first_screen(
        "http://h:1", {"table3": ["cub_n1"]}, store, chromium
    )
    assert problems == [
        "experiment 'table3' has no description",
        "experiment 'table3': mlflow.experimentKind is 'genai_development', not "
        "'custom_model_development'",
        "experiment 'table3': http://h:1/#/experiments/1?workflowType=machine_learning "
        "shows the traces page (runs not rendered: cub_n1)",
    ]
    described = {"table3": STORE["table3"]}
    _, problems = ui_check.check_first_screen(
        "http://h:1", {"table3": ["cub_n1"]}, described, FakeChromium({})
    )
    assert "experiment list: description of 'table3' not shown" in problems


def test_no_chromium_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PATH", str(tmp_path))  # no chromium here
    args = ["--tracking-uri", f"sqlite:///{tmp_path / 'none.db'}"]
    assert ui_check.main([*args, *_expect_args(EXPECTED)]) == 2
    assert "chromium not installed: apt-get install chromium" in capsys.readouterr().err


def test_missing_store_is_a_clear_error(tmp_path, capsys):
    args = ["--tracking-uri", f"sqlite:///{tmp_path / 'none.db'}", "--no-browser"]
    assert ui_check.main([*args, *_expect_args(EXPECTED)]) == 2
    assert "no MLflow store at" in capsys.readouterr().err
    assert not (tmp_path / "none.db").exists()  # not created by the check


def test_missing_run_exits_1(monkeypatch, capsys):
    fake = {"table3": {"id": "1", "runs": ["cub_n1", "cub_n14"]}}
    monkeypatch.setattr(ui_check, "list_store", lambda base: fake)
    args = ["--tracking-uri", "http://127.0.0.1:9", "--no-browser"]  # no server needed
    args += ["--expect", "table3=cub_n1,not_a_run", "--expect", "table9=cub_n1"]
    assert ui_check.main(args) == 1
    err = capsys.readouterr().err
    assert "experiment 'table3': runs missing: not_a_run" in err
    assert "experiment 'table9' missing (expected runs: cub_n1)" in err


@pytest.mark.slow
@pytest.mark.skipif(
    not any(shutil.which(n) for n in ui_check.CHROMIUM_NAMES),
    reason="chromium not installed (CI: apt-get install -y --no-install-recommends chromium)",
)
def test_ui_shows_every_run(store, tmp_path, capsys):
    png, report_path = tmp_path / "ui.png", tmp_path / "report.json"
    args = [
        "--tracking-uri",
        store,
        "--screenshot",
        str(png),
        "--report",
        str(report_path),
    ]
    args += ["--timeout", "90", "--no-pages"]
    rc = ui_check.main([*args, *_expect_args(EXPECTED)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    report = json.loads(report_path.read_text())
    # every run, over REST and in the rendered page
    for exp, names in EXPECTED.items():
        assert set(names) <= set(report["store"][exp]["runs"])
        assert report["dom"][exp] == {"found": sorted(names), "missing": []}
    assert report["problems"] == []
    # the first screen: descriptions in the list (and on the home page), each
    # experiment opening on its runs table, not the GenAI trace page
    first = report["first_screen"]
    assert first["list"]["table3"] == {
        "description": "Paper table table3_cub: Mask IoU on CUB.",
        "shown": True,
    }
    assert first["list"]["table4"]["shown"]
    assert all(v["shown"] for v in first["home"].values()) and first["home"]
    for exp, names in EXPECTED.items():
        assert first["pages"][exp] == {"opens_on": "runs", "runs_found": names}
    # MLflow 3.18: a plain link follows the browser's GenAI / Model training switch
    assert first["plain_link"]["opens_on"] in ("runs", "traces")
    # the compare view, the home page, the experiment list and one page per experiment
    shots = [png, tmp_path / "ui_home.png", tmp_path / "ui_experiments.png"]
    shots += [tmp_path / f"ui_{e}.png" for e in EXPECTED]
    assert report["screenshots"] == [str(p) for p in shots]
    Image = pytest.importorskip("PIL.Image")
    for p in shots:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert p.stat().st_size > 20_000, p
        with Image.open(p) as im:
            assert im.size == (1400, 900)
            colours = im.convert("RGB").getcolors(maxcolors=1 << 16)
            assert colours is None or len(colours) > 50, f"{p} looks blank"
    # the server's process group is gone
    with pytest.raises(ProcessLookupError):
        os.killpg(report["server_pid"], 0)


# ----------------------------------------------------------------- the offline pages


def _png(tmp_path: Path, rgb: np.ndarray) -> Path:
    path = tmp_path / "x.png"
    Image.fromarray(rgb.astype(np.uint8)).save(path)
    return path


def test_marks_count_coloured_pixels_not_grey_ones(tmp_path):
    img = np.full((50, 80, 3), 255)
    img[10, :] = 120  # a grey grid line
    img[20:40, 30] = (40, 40, 40)  # grey text
    assert ui_check.marks(_png(tmp_path, img)) == 0
    img[25, 5:75] = (78, 121, 167)  # a blue line (70 px)
    img[30, 5:15] = (242, 142, 43)  # an orange one (10 px)
    assert ui_check.marks(_png(tmp_path, img)) == 80
    assert ui_check.marks(_png(tmp_path, img).read_bytes()) == 80


def test_blank_is_a_screenshot_of_one_colour_or_next_to_it(tmp_path):
    img = np.full((100, 100, 3), 255)
    assert ui_check.blank(_png(tmp_path, img))
    img[0, :30] = 0  # 0.3 % of the pixels
    assert ui_check.blank(_png(tmp_path, img))
    rng = np.random.default_rng(0)
    img[20:60, 20:60] = rng.integers(0, 255, (40, 40, 3))
    assert not ui_check.blank(_png(tmp_path, img))


def test_vega_plots_lists_each_embed_and_whether_it_has_data():
    page = (
        '<div id = "a_json"><script type = "text/javascript">\n'
        '            var spec = {"data": {"values": [{"x": 1}]}};\n'
        "            vegaEmbed('#a_json', spec);\n</script></div>"
        "<div id = \"b_json\"><script>\n var spec = {};\n vegaEmbed('#b_json', spec);"
    )
    assert ui_check.vega_plots(page) == [("a_json", True), ("b_json", False)]


def test_vega_source_reads_the_templates_loader_classes():
    assert ui_check.vega_source("vega-vendored") == "vendored"
    assert ui_check.vega_source("vega-cdn") == "cdn"
    assert ui_check.vega_source("vega-cdn no-vega") == "none"
    assert ui_check.vega_source(None) == "none"


def _report_page(folder: Path, hide_lines: bool = False) -> Path:
    """A report page with cub_n10 and cub_n14 curves; ``hide_lines`` makes the
    browser draw none of them (a blank plot to catch)."""
    base = load_params(ROOT / "params.yaml")
    first = next(iter(base.settings.values()))
    settings = {
        n: dataclasses.replace(first, meanshapes=10) for n in ("cub_n10", "cub_n14")
    }
    params = dataclasses.replace(base, settings=settings)

    def log(scale: float) -> list[dict]:
        return [
            {"epoch": e, "train/total": scale * 5 / e, "val/mask_iou": scale * 0.1 * e}
            | {"val/selection_acc": scale * 0.9}
            for e in range(1, 6)
        ]

    folder.mkdir(parents=True)
    page = folder / "index.html"
    curves = {"cub_n10": log(1.0), "cub_n14": log(0.5)}
    write_report_page(page, [], [], params, [], {}, curves=curves)
    if hide_lines:
        hide = "svg.curve polyline, svg.curve circle { display: none; }"
        page.write_text(page.read_text().replace("</style>", f"{hide}</style>"))
    return page


@needs_chromium
def test_the_report_pages_curves_are_drawn_or_named_blank(tmp_path):
    page = _report_page(tmp_path / "ok")
    stem = tmp_path / "ok" / "ui"
    with DevTools((1200, 800)) as dt:
        report, problems = ui_check.check_report_page(dt, page, stem)
        assert problems == []
        charts = report["charts"]  # cub_n14 is in 3 tables, cub_n10 in the last
        tables = ["table3_cub", "supp_pretrain_cub", "supp_cub_meanshapes"]
        assert [c["table"] for c in charts] == [t for t in tables for _ in range(3)]
        assert [c["lines"] for c in charts] == [1] * 6 + [2] * 3
        assert all(c["marks"] >= ui_check.MIN_MARKS for c in charts)
        shots = [Path(f"{stem}_report.png"), Path(f"{stem}_report_curves.png")]
        assert report["screenshots"] == [str(p) for p in shots]
        with Image.open(shots[0]) as im:
            assert im.size == (1200, 800)
        blank = _report_page(tmp_path / "blank", hide_lines=True)
        _, problems = ui_check.check_report_page(dt, blank, tmp_path / "blank" / "ui")
    assert len(problems) == 9, problems
    assert "chart 'Total loss (train)' of table3_cub has 1 line but" in problems[0]
    assert (
        "chart 'Total loss (train)' of supp_cub_meanshapes has 2 lines" in problems[6]
    )
    assert all(p.endswith("(blank plot)") for p in problems)


@needs_chromium
def test_a_page_without_curves_fails(tmp_path):
    page = tmp_path / "index.html"
    page.write_text("<!doctype html><title>x</title><p>" + "only text " * 200)
    with DevTools((800, 600)) as dt:
        _, problems = ui_check.check_report_page(dt, page, tmp_path / "ui")
    assert problems == [f"{page}: no training curves (svg.curve)"]


@needs_chromium
@pytest.mark.skipif(not VEGA, reason="Vega not vendored: make viewer")
def test_pages_only_main_checks_both_pages(tmp_path, capsys):
    from dvc_render import VegaRenderer, render_html

    project = tmp_path / "project"  # dvc_plots/ beside reports/vendor/vega/
    (project / "reports" / "vendor").mkdir(parents=True)
    (project / "reports" / "vendor" / "vega").symlink_to(PLOTS.out)
    rows = [{"epoch": e, "loss": 3 / e, "rev": "workspace"} for e in range(1, 6)]
    plots = Path(
        render_html(
            [VegaRenderer(rows, "train.json", x="epoch", y="loss")],
            project / "dvc_plots" / "index.html",
            html_template=str(PLOTS.lock_dir / "template.html"),
        )
    )
    report_page = _report_page(tmp_path / "report")
    out = tmp_path / "shots" / "ui.png"
    args = [
        "--no-mlflow",
        "--report-page",
        str(report_page),
        "--plots-page",
        str(plots),
    ]
    args += ["--screenshot", str(out), "--report", str(tmp_path / "r.json")]
    rc = ui_check.main(args)
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    assert "ui_check: ok, the pages' plots drawn" in printed.out
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["pages"]["plots_page"]["vega"] == "vendored"
    assert report["pages"]["plots_page"]["marks"]["train_json"] >= ui_check.MIN_MARKS
    names = ["ui_report.png", "ui_report_curves.png", "ui_dvc_plots.png"]
    assert report["screenshots"] == [str(out.parent / n) for n in names]
