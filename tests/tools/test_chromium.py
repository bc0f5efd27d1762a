"""tools/chromium.py's DevTools page: JavaScript, element boxes and a region captured
below the first screen. Skipped without chromium."""

import numpy as np
import pytest
from PIL import Image

from tools import chromium

pytestmark = pytest.mark.skipif(
    chromium.find_chromium() is None, reason="chromium not installed"
)

# a red square 1500 px down the page, below a 400 x 300 viewport
PAGE = (
    "<!doctype html><body style='margin:0'><div style='height:1500px'></div>"
    "<div id='sq' style='width:40px;height:30px;margin-left:20px;background:#f00'>"
    "</div><div style='height:500px'></div><script>window.done = 6 * 7;</script>"
)


def test_devtools_reads_the_page_and_captures_a_region_below_the_first_screen(
    tmp_path,
):
    page = tmp_path / "p.html"
    page.write_text(PAGE)
    with chromium.DevTools((400, 300)) as dt:
        dt.goto(page.as_uri())
        assert dt.evaluate("window.done") == 42
        assert dt.wait_for("document.getElementById('sq') !== null") is True
        (box,) = dt.boxes("#sq")
        assert box == (20, 1500, 40, 30)
        shot = dt.screenshot(tmp_path / "sq.png", box)
        viewport = dt.screenshot(tmp_path / "view.png")
        with pytest.raises(chromium.DevToolsError, match="timed out"):
            dt.wait_for("false", timeout_s=0.3)
        with pytest.raises(chromium.DevToolsError, match="nope"):
            dt.evaluate("(() => { throw new Error('nope'); })()")
    rgb = np.asarray(Image.open(shot).convert("RGB"))
    assert rgb.shape == (30, 40, 3) and (rgb == (255, 0, 0)).all()
    assert Image.open(viewport).size == (400, 300)


def test_devtools_offline_fails_every_host_name(tmp_path):
    page = tmp_path / "p.html"
    page.write_text(
        "<script>fetch('http://example.com/').then(() => window.r = 'online',"
        " () => window.r = 'offline');</script>"
    )
    with chromium.DevTools((200, 200), offline=True) as dt:
        dt.goto(page.as_uri())
        assert dt.wait_for("window.r", timeout_s=30) == "offline"
