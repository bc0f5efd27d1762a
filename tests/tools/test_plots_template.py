"""The ``dvc plots show`` / ``dvc plots diff`` page: tools/plots/template.html.

DVC fills the template (``plots.html_template`` in .dvc/config) with one div per plot;
the page loads the Vega vendored by ``make viewer`` (reports/vendor/vega/) instead of
DVC's CDN scripts. A throw-away DVC project in ``tmp_path`` with one plot file runs
the real ``dvc plots show``; its page is opened from ``file://`` in headless Chromium
with every network lookup failing. Skipped without chromium, and the drawing test
without the vendored Vega.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tools import chromium
from tools.vendor_viewer import PLOTS

ROOT = Path(__file__).resolve().parents[2]
TEMPLATE = ROOT / "tools" / "plots" / "template.html"
VENDORED = all((PLOTS.out / Path(f).name).is_file() for _, f in PLOTS.files)
DVC = [str(Path(sys.executable).with_name("dvc"))]
needs_chromium = pytest.mark.skipif(
    chromium.find_chromium() is None, reason="chromium not installed"
)


def test_the_repositorys_dvc_config_uses_the_template():
    from dvc.repo import Repo

    with Repo(str(ROOT)) as repo:
        path = repo.config["plots"]["html_template"]
        # DVC reads a relative path from the .dvc/ folder (dvc/commands/plots.py)
        assert Path(repo.dvc_dir, path).resolve() == TEMPLATE


def test_the_template_has_dvcs_plot_placeholder_and_not_its_cdn_scripts(tmp_path):
    text = TEMPLATE.read_text()
    assert text.count("{plot_divs}") == 1  # DVC replaces every occurrence
    assert "{scripts}" not in text  # else DVC adds its CDN <script> tags
    from dvc_render import VegaRenderer, render_html

    rows = [{"epoch": e, "loss": 1 / e, "rev": "workspace"} for e in (1, 2, 3)]
    out = Path(render_html(
        [VegaRenderer(rows, "plots/loss.json", x="epoch", y="loss")],
        tmp_path / "dvc_plots" / "index.html",
        html_template=str(TEMPLATE),
    ))  # fmt: skip
    page = out.read_text()
    assert "vegaEmbed('#plots_loss_json', spec)" in page
    assert '<script src="https://cdn.jsdelivr.net' not in page
    assert '<script src="../reports/vendor/vega/vega.min.js"></script>' in page


def dvc_project(folder: Path, vendored: bool) -> Path:
    """A DVC project with one plot file and the template; the page it shows.

    With ``vendored`` its reports/vendor/vega links to the repository's, as
    ``make viewer`` builds it.
    """
    folder.mkdir(parents=True)
    env = dict(os.environ, DVC_NO_ANALYTICS="1")
    subprocess.run([*DVC, "init", "--no-scm", "-q"], cwd=folder, check=True, env=env)
    with open(folder / ".dvc" / "config", "a") as f:
        f.write(f"[plots]\n    html_template = {TEMPLATE}\n")
    (folder / "dvc.yaml").write_text(
        "plots:\n  - train.json:\n      x: epoch\n      y: loss\n"
    )
    rows = ",".join(f'{{"epoch": {e}, "loss": {5 / e:.3f}}}' for e in range(1, 7))
    (folder / "train.json").write_text(f"[{rows}]\n")
    if vendored:
        (folder / "reports" / "vendor").mkdir(parents=True)
        (folder / "reports" / "vendor" / "vega").symlink_to(PLOTS.out)
    got = subprocess.run(
        [*DVC, "plots", "show"], cwd=folder, env=env, capture_output=True, text=True
    )
    assert got.returncode == 0, got.stderr
    return folder / "dvc_plots" / "index.html"


def _drawn(dt: chromium.DevTools, tmp_path: Path) -> int:
    """Coloured pixels of the first Vega plot (its line), 0 when there is none."""
    boxes = [b for b in dt.boxes(".vega-embed canvas.marks") if b[2] * b[3] > 0]
    if not boxes:
        return 0
    rgb = np.asarray(Image.open(dt.screenshot(tmp_path / "plot.png", boxes[0])))
    rgb = rgb[..., :3].astype(int)
    return int(((rgb.max(-1) - rgb.min(-1)) >= 60).sum())


@needs_chromium
@pytest.mark.skipif(not VENDORED, reason="Vega not vendored: make viewer")
def test_dvc_plots_show_draws_offline_with_the_vendored_vega(tmp_path):
    page = dvc_project(tmp_path / "project", vendored=True)
    with chromium.DevTools((900, 600)) as dt:
        dt.goto(page.as_uri())
        dt.wait_for("!!document.querySelector('.vega-embed canvas.marks')", 30)
        time.sleep(0.5)  # Vega paints the canvas just after adding it
        classes = dt.evaluate("document.documentElement.className")
        drawn = _drawn(dt, tmp_path)
    assert classes == "vega-vendored"  # no CDN request made
    assert drawn > 100, f"the line covers {drawn} pixels"


@needs_chromium
def test_without_the_vendored_vega_offline_the_page_says_what_to_run(tmp_path):
    page = dvc_project(tmp_path / "project", vendored=False)
    with chromium.DevTools((900, 600)) as dt:
        dt.goto(page.as_uri())
        # the CDN fallback fails offline
        dt.wait_for("document.documentElement.classList.contains('no-vega')", 30)
        note = dt.evaluate(
            "getComputedStyle(document.getElementById('no-vega')).display"
        )
        text = dt.evaluate("document.getElementById('no-vega').textContent")
        drawn = _drawn(dt, tmp_path)
    assert note == "block" and "make viewer" in text and drawn == 0
