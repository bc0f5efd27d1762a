"""The report page in headless Chromium: a mesh and the training curves are drawn,
offline, from ``file://``.

The page is built from small generated inputs (one fake table and figure, a red
icosphere .glb as the one setting's mesh) next to a copy of the vendored viewer
(``make viewer``), opened as a file with every network lookup failing, and captured
with WebGL on SwiftShader. The viewer box is found by its backdrop colour
(``VIEWER_BACKGROUND``); the mesh must cover part of it in red. Skipped without
chromium, or without the vendored viewer for the drawing test. The curves (inline
SVG) are captured chart by chart over the DevTools protocol, below the first screen.
"""

import dataclasses
import io
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.config import load_params
from pipeline.reports import (
    CHART_SIZE,
    CURVE_METRICS,
    PALETTE,
    VIEWER_BACKGROUND,
    VIEWER_SRC,
    MeshView,
    figure_name,
    png_bytes,
    write_report_page,
)
from pipeline.tables import FilledTable
from tools import chromium

ROOT = Path(__file__).resolve().parents[1]
VIEWER = ROOT / "reports" / VIEWER_SRC
SETTING = "birds"

pytestmark = pytest.mark.skipif(
    chromium.find_chromium() is None, reason="chromium not installed"
)


def red_icosphere_glb() -> bytes:
    """A level-3 icosphere (642 verts) in flat red, as binary glTF."""
    trimesh = pytest.importorskip("trimesh")
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    mesh.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(
            baseColorFactor=[230, 20, 20, 255], metallicFactor=0.0, roughnessFactor=1.0
        )
    )
    return mesh.export(file_type="glb")


def build_page(folder: Path, with_viewer: bool) -> Path:
    """index.html of one setting with the red mesh, a table and a figure."""
    base = load_params(ROOT / "params.yaml")
    first = next(iter(base.settings.values()))
    params = dataclasses.replace(
        base, settings={SETTING: first}, descriptions={SETTING: "fake"}
    )
    table = FilledTable(
        "table9_fake",
        "fake",
        ["Approach / setting", "IoU (paper)", "IoU (ours)"],
        [["Ours", "0.7", "0.5"]],
    )
    fig = figure_name("qualitative", SETTING)
    (folder / "figures").mkdir(parents=True)
    Image.new("RGB", (40, 20), (0, 90, 200)).save(folder / "figures" / fig)
    crop = png_bytes(np.full((3, 16, 16), 0.3, np.float32))
    meshes = {SETTING: [MeshView(red_icosphere_glb(), crop, "test image 0")]}
    if with_viewer:
        (folder / VIEWER_SRC).parent.mkdir(parents=True)
        shutil.copyfile(VIEWER, folder / VIEWER_SRC)
    page = folder / "index.html"
    write_report_page(page, [table], [], params, [fig], meshes)
    return page


def viewer_box(shot: np.ndarray) -> tuple[slice, slice]:
    """Rows and columns of the screenshot's viewer (its backdrop's bounding box)."""
    bg = np.array([int(VIEWER_BACKGROUND[i : i + 2], 16) for i in (1, 3, 5)])
    ys, xs = np.nonzero((shot == bg).all(-1))
    assert len(ys) > 1000, "no viewer backdrop in the screenshot"
    return slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1)


@pytest.mark.skipif(not VIEWER.is_file(), reason="viewer not vendored: make viewer")
def test_the_page_draws_the_mesh_offline_from_file(tmp_path):
    page = build_page(tmp_path / "report", with_viewer=True)
    png = chromium.screenshot(page.as_uri(), tmp_path / "shot.png", (1000, 1400))
    shot = np.asarray(Image.open(io.BytesIO(png.read_bytes())).convert("RGB")).astype(
        int
    )
    rows, cols = viewer_box(shot)
    box = shot[rows, cols]
    # the CSS size of a viewer (420 x 320), less a loading bar's rows at its top
    assert box.shape[1] == 420 and 300 <= box.shape[0] <= 320, box.shape
    r, g, b = box[..., 0], box[..., 1], box[..., 2]
    red = (r > 90) & (r > g + 50) & (r > b + 50)
    # the sphere fills about a third of the box at model-viewer's framing
    assert red.mean() > 0.1, f"only {red.mean():.1%} of the viewer is mesh"


def test_without_the_viewer_the_page_says_so(tmp_path):
    page = build_page(tmp_path / "report", with_viewer=False)
    dom = chromium.dump_dom(page.as_uri(), budget_ms=3000)
    html_tag = dom[dom.index("<html") : dom.index(">", dom.index("<html"))]
    assert "no-viewer" in html_tag
    assert "make viewer" in dom and "table9_fake" in dom


def curves_page(folder: Path) -> Path:
    """index.html of cub_n10 and cub_n14 with 6-epoch training logs, apart."""
    base = load_params(ROOT / "params.yaml")
    first = next(iter(base.settings.values()))
    params = dataclasses.replace(
        base,
        settings={
            name: dataclasses.replace(first, meanshapes=n)
            for name, n in (("cub_n10", 10), ("cub_n14", 14))
        },
        descriptions={"cub_n10": "fake", "cub_n14": "fake"},
    )

    def log(scale: float) -> list[dict]:
        return [
            {"epoch": e, "train/total": scale * 9 / e, "val/mask_iou": scale * 0.1 * e}
            | {"val/selection_acc": scale * (0.5 + 0.05 * e)}
            for e in range(1, 7)
        ]

    folder.mkdir(parents=True)
    page = folder / "index.html"
    curves = {"cub_n10": log(1.0), "cub_n14": log(0.6)}
    write_report_page(page, [], [], params, [], {}, curves=curves)
    return page


def test_the_training_curves_are_drawn_offline_from_file(tmp_path):
    page = curves_page(tmp_path / "report")
    with chromium.DevTools((1000, 800)) as dt:
        dt.goto(page.as_uri())
        boxes = dt.boxes("#c-supp_cub_meanshapes svg.curve")
        assert len(boxes) == len(CURVE_METRICS)
        assert all((w, h) == CHART_SIZE for _, _, w, h in boxes)
        assert max(y for _, y, _, _ in boxes) + CHART_SIZE[1] > 0  # laid out
        for i, box in enumerate(boxes):
            shot = dt.screenshot(tmp_path / f"chart{i}.png", box)
            rgb = np.asarray(Image.open(shot).convert("RGB")).astype(int)
            for color in PALETTE[:2]:  # both settings' lines
                want = np.array([int(color[k : k + 2], 16) for k in (1, 3, 5)])
                near = (np.abs(rgb - want).sum(-1) < 60).sum()
                assert near > 40, f"chart {i}: {color} drawn on {near} pixels"
