"""The report page (reports/index.html) as text: tables, training curves, figures,
embedded meshes.

The page is built from fakes (a two-setting params, one table, PNG bytes standing in
for a mesh); tests/test_reports_page.py opens it in headless Chromium.
"""

import base64
import dataclasses
import io
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.config import Setting, load_params
from pipeline.reports import (
    CURVE_METRICS,
    GLB_MIME,
    VIEWER_SRC,
    Curve,
    MeshView,
    curve_points,
    curve_svg,
    figure_name,
    nice_ticks,
    png_bytes,
    report_html,
    write_report_page,
    write_reports_readme,
)
from pipeline.tables import FilledTable
from pipeline.tables.claims import summarize_claims

ROOT = Path(__file__).resolve().parents[1]


class _Tags(HTMLParser):
    """Every start tag as (tag, attrs dict), and the text of each <td>/<th>."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.cells: list[tuple[str, str | None, str]] = []  # (tag, class, text)
        self._cell: list | None = None

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag in ("td", "th"):
            self._cell = [tag, dict(attrs).get("class"), ""]

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[2] += data

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.cells.append(tuple(self._cell))
            self._cell = None


def _setting(**kw) -> Setting:
    base = dict(
        dataset="cub",
        classes=("bird",),
        meanshapes=1,
        masks="gt",
        subdivision=(3, 4),
        pretrained=True,
        twin=None,
    )
    return Setting(**{**base, **kw})


def _params():
    base = load_params(ROOT / "params.yaml")
    return dataclasses.replace(
        base,
        settings={
            "birds": _setting(),
            "birds_scratch": _setting(pretrained=False, twin="birds"),
        },
        descriptions={
            "birds": "Birds, 1 meanshape",
            "birds_scratch": "<b>scratch</b> & co",
        },
    )


TABLE = FilledTable(
    "table9_fake",
    "A fake table",
    ["Approach / setting", "3D IoU (paper)", "3D IoU (ours)", "Ours on"],
    [["CMR", "0.640", "-", "published"], ["Ours", "0.700", "0.512", "synthetic"]],
    ["birds_scratch: same run as birds"],
)
GLB = [b"glTF fake mesh 0", b"glTF fake mesh 1"]
THUMB = png_bytes(np.full((3, 8, 8), 0.5, np.float32))


def _page(**kw) -> str:
    args = dict(
        tables=[TABLE],
        claims=summarize_claims(
            {"aerocar_n1": {"iou3d_surface": 0.4}, "aerocar_n2": {"iou3d_surface": 0.5}}
        ),
        params=_params(),
        figures=[figure_name("qualitative", "birds")],
        samples=["cub-gt.png"],
        meshes={
            "birds": [MeshView(g, THUMB, f"test image {i}") for i, g in enumerate(GLB)]
        },
        notes={"birds_scratch": "no ImageNet weights: birds already trained"},
    )
    return report_html(**{**args, **kw})


def _parse(text: str) -> _Tags:
    p = _Tags()
    p.feed(text)
    return p


def test_each_table_shows_the_papers_number_beside_ours():
    cells = _parse(_page()).cells
    head = [(tag, cls, text) for tag, cls, text in cells if tag == "th"]
    i = head.index(("th", "paper", "3D IoU (paper)"))
    assert head[i + 1] == ("th", "ours", "3D IoU (ours)")
    row = [text for tag, cls, text in cells if tag == "td"]
    assert ["Ours", "0.700", "0.512", "synthetic"] == row[row.index("Ours") :][:4]
    tds = {text: cls for tag, cls, text in cells if tag == "td"}
    assert tds["0.700"] == "paper" and tds["0.512"] == "ours"
    page = _page()
    assert 'href="tables/table9_fake.csv"' in page
    assert "birds_scratch: same run as birds" in page


def test_each_settings_meshes_are_embedded_glb_files_with_their_inputs():
    tags = _parse(_page()).tags
    buttons = [a for t, a in tags if t == "button" and "data-glb" in a]
    prefix = f"data:{GLB_MIME};base64,"
    assert [
        base64.b64decode(b["data-glb"].removeprefix(prefix)) for b in buttons
    ] == GLB
    assert all(b["data-glb"].startswith(prefix) for b in buttons)
    assert [b["data-file"] for b in buttons] == ["birds_0.glb", "birds_1.glb"]
    thumbs = [a["src"] for t, a in tags if t == "img" and a["src"].startswith("data:")]
    assert len(thumbs) == 2
    png = base64.b64decode(thumbs[0].removeprefix("data:image/png;base64,"))
    assert Image.open(io.BytesIO(png)).size == (8, 8)
    viewers = [a for t, a in tags if t == "model-viewer"]
    assert len(viewers) == 1 and "camera-controls" in viewers[0]


def test_a_setting_without_meshes_says_why_and_keeps_its_figures_links():
    page = _page()
    section = page[page.index('id="s-birds_scratch"') :]
    assert "No meshes: no ImageNet weights: birds already trained." in section
    assert "<model-viewer" not in section
    page = _page(notes={})
    assert "No meshes: not evaluated." in page


def test_figures_are_relative_links_to_the_files_present_only():
    tags = _parse(_page()).tags
    srcs = [
        a["src"] for t, a in tags if t == "img" and not a["src"].startswith("data:")
    ]
    assert srcs == ["samples/cub-gt.png", "figures/qualitative_birds.png"]
    assert "figures/meanshapes_birds.png" not in _page()


def test_the_page_needs_no_network_and_loads_the_vendored_viewer():
    page = _page()
    tags = _parse(page).tags
    urls = [v for _, a in tags for k, v in a.items() if k in ("src", "href") and v]
    assert not [u for u in urls if re.match(r"^(https?:)?//", u)], urls
    scripts = [a.get("src") for t, a in tags if t == "script" and a.get("src")]
    assert scripts == [VIEWER_SRC] and not VIEWER_SRC.startswith("/")
    # a missing viewer is reported on the page, not a blank box
    assert 'id="no-viewer"' in page and "make viewer" in page


def test_text_is_escaped():
    page = _page()
    assert "&lt;b&gt;scratch&lt;/b&gt; &amp; co" in page
    assert "<b>scratch</b>" not in page


def test_write_report_page_and_the_readme_link_to_it(tmp_path):
    write_report_page(tmp_path / "index.html", [TABLE], [], _params(), [], {})
    assert (tmp_path / "index.html").read_text().startswith("<!doctype html>")
    write_reports_readme(tmp_path / "README.md", [TABLE], [], _params())
    readme = (tmp_path / "README.md").read_text()
    assert "[index.html](index.html)" in readme
    assert readme.count("(samples/") == 1  # birds and birds_scratch: one mask set


def test_png_bytes_accepts_chw_float_and_hwc_uint8():
    chw = np.zeros((3, 5, 7), np.float32)
    chw[0] = 1.0
    img = Image.open(io.BytesIO(png_bytes(chw)))
    assert img.size == (7, 5) and img.getpixel((0, 0)) == (255, 0, 0)
    hwc = np.full((5, 7, 3), 9, np.uint8)
    assert Image.open(io.BytesIO(png_bytes(hwc))).getpixel((6, 4)) == (9, 9, 9)


# ------------------------------------------------------------------ training curves


def _log(epochs: int, *, sel: bool = True, total0: float = 50.0) -> list[dict]:
    """A training log as reports/plots/<setting>.json holds it (one row per epoch)."""
    rows = []
    for e in range(1, epochs + 1):
        row = {"epoch": float(e), "train/total": total0 / e, "val/mask_iou": 0.1 * e}
        if sel:
            row["val/selection_acc"] = 0.5 + 0.05 * e
        rows.append(row)
    return rows


def _cub_params():
    """cub_n1 and cub_n14 (table3_cub, supp_pretrain_cub, supp_cub_meanshapes) and
    cub_n14_scratch (supp_pretrain_cub)."""
    return dataclasses.replace(
        _params(),
        settings={
            "cub_n1": _setting(),
            "cub_n14": _setting(meanshapes=14),
            "cub_n14_scratch": _setting(meanshapes=14, pretrained=False),
        },
        descriptions={n: n for n in ("cub_n1", "cub_n14", "cub_n14_scratch")},
    )


def test_curve_points_sorts_by_epoch_and_skips_missing_and_non_finite():
    rows = [
        {"epoch": 3.0, "m": 0.3},
        {"epoch": 1.0, "m": 0.1},
        {"epoch": 2.0},
        {"epoch": 4.0, "m": float("nan")},
        {"epoch": 5.0, "m": "n/a"},
    ]
    x, y = curve_points(rows, "m")
    assert x.tolist() == [1.0, 3.0] and y.tolist() == [0.1, 0.3]
    x, y = curve_points(rows, "absent")
    assert x.shape == (0,) and y.shape == (0,)


def test_nice_ticks_known_answers():
    assert nice_ticks(1, 10, 5) == [0, 2, 4, 6, 8, 10]
    assert nice_ticks(0.353, 0.447, 4) == [0.35, 0.375, 0.4, 0.425, 0.45]
    assert nice_ticks(20.5, 101, 4) == [0, 25, 50, 75, 100, 125]
    flat = nice_ticks(1.0, 1.0, 4)  # widened around the value
    assert flat[0] < 1.0 < flat[-1]
    with pytest.raises(ValueError, match="not finite"):
        nice_ticks(0.0, float("inf"))


def test_curve_svg_draws_one_polyline_per_curve_inside_the_plot_area():
    x = np.arange(1.0, 6.0)
    svg = curve_svg(
        "Mask <IoU>",
        [
            Curve("a", "#ff0000", x, x / 10),
            Curve("b", "#00ff00", x[:1], x[:1] / 20),  # one point: a dot
            Curve("empty", "#0000ff", x[:0], x[:0]),  # nothing drawn
        ],
        size=(300, 200),
        limits=(0.0, 1.0),
    )
    tags = _parse(svg).tags
    lines = [a for t, a in tags if t == "polyline"]
    assert [a["data-setting"] for a in lines] == ["a", "b"]
    pts = np.array(
        [p.split(",") for p in lines[0]["points"].split()], dtype=float
    )  # (5, 2) pixel coordinates
    area = next(a for t, a in tags if t == "rect")
    x0, y0 = float(area["x"]), float(area["y"])
    x1, y1 = x0 + float(area["width"]), y0 + float(area["height"])
    assert ((pts[:, 0] >= x0) & (pts[:, 0] <= x1)).all()
    assert ((pts[:, 1] >= y0) & (pts[:, 1] <= y1)).all()
    assert (np.diff(pts[:, 0]) > 0).all() and (np.diff(pts[:, 1]) < 0).all()  # rising
    assert sum(t == "circle" for t, _ in tags) == 6  # 5 + 1 points
    assert "Mask &lt;IoU&gt;" in svg and "<IoU>" not in svg
    y_ticks = re.findall(r'class="tick"[^>]*text-anchor="end">([-\d.]+)<', svg)
    assert max(map(float, y_ticks)) <= 1.0  # an IoU's axis stops at its limit


def test_curve_svg_without_data_says_so():
    svg = curve_svg("Total loss", [])
    assert "no data" in svg and "<polyline" not in svg


def test_curve_svg_rejects_x_and_y_of_different_shapes():
    bad = Curve("a", "#000", np.arange(3.0), np.arange(4.0))
    with pytest.raises(ValueError, match=r"curve 'a': x and y must be \(E,\) alike"):
        curve_svg("t", [bad])


def test_the_page_overlays_each_paper_tables_settings():
    curves = {"cub_n1": _log(4, sel=False), "cub_n14": _log(4), "cub_n14_scratch": []}
    notes = {"cub_n14_scratch": "no ImageNet weights: cub_n14 already trained"}
    page = _page(params=_cub_params(), curves=curves, notes=notes)
    assert '<a href="#curves">Curves</a>' in page
    section = page[page.index('<section id="curves">') : page.index('id="figures"')]
    groups = re.findall(r'<article class="curves" id="c-([^"]+)">', section)
    assert groups == ["table3_cub", "supp_pretrain_cub", "supp_cub_meanshapes"]
    table3 = section[section.index('id="c-table3_cub"') :]
    table3 = table3[: table3.index("</article>")]
    titles = re.findall(r'<svg class="curve"[^>]*aria-label="([^"]+)"', table3)
    assert titles == [t for _, t, _ in CURVE_METRICS]
    charts = table3.split('<svg class="curve"')[1:]
    drawn = [re.findall(r'data-setting="([^"]+)"', c) for c in charts]
    # selection accuracy is not logged with one meanshape
    assert drawn == [["cub_n1", "cub_n14"], ["cub_n1", "cub_n14"], ["cub_n14"]]
    assert "cub_n1</a> (not logged: selection accuracy, one meanshape)" in table3
    pretrain = section[section.index('id="c-supp_pretrain_cub"') :]
    assert (
        "cub_n14_scratch</a> (no curves: no ImageNet weights: cub_n14 already "
        "trained)" in pretrain
    )


def test_a_setting_without_a_training_log_is_named():
    page = _page(params=_cub_params(), curves={"cub_n14": _log(2)})
    assert "cub_n1</a> (no curves: no training log)" in page


def test_the_page_without_tabled_settings_has_no_charts():
    page = _page(curves={"birds": _log(3)})
    assert "No paper table shows a setting of this profile." in page
    assert '<svg class="curve"' not in page
