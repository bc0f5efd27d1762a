"""tools/vendor_viewer.py with a fake npm: what it copies, when it skips, how it fails;
and the two committed locks it installs (the 3D viewer's and the plots page's Vega)."""

import dataclasses
import json
import stat
import sys
from pathlib import Path

import pytest

from pipeline.reports import VIEWER_SRC
from tools import vendor_viewer as V

ROOT = Path(__file__).resolve().parents[2]

# A stand-in for `npm ci --prefix DIR`: installs the packages of DIR/package-lock.json
# (a package.json and a LICENSE each, the bundle for model-viewer) unless FAKE_NPM_FAIL
# / _SKIP say not; a lock entry's "fake" field names the repository of a package
# installed without a LICENSE.
FAKE_NPM = """\
import json, os, sys
from pathlib import Path
prefix = Path(sys.argv[sys.argv.index("--prefix") + 1])
if os.environ.get("FAKE_NPM_FAIL"):
    print("npm ERR! network", file=sys.stderr); sys.exit(1)
lock = json.loads((prefix / "package-lock.json").read_text())
for key, meta in lock["packages"].items():
    if not key or key.endswith(os.environ.get("FAKE_NPM_SKIP", "//")):
        continue
    d = prefix / key
    d.mkdir(parents=True, exist_ok=True)
    repo = meta.get("fake")
    (d / "package.json").write_text(json.dumps({"repository": repo or "x/y"}))
    if repo is None:
        (d / "LICENSE").write_text(f"licence of {key}\\n")
    if key.endswith("model-viewer"):
        (d / "dist").mkdir(exist_ok=True)
        (d / "dist" / "model-viewer-umd.min.js").write_text("/* bundle */\\n")
"""


@pytest.fixture
def setup(tmp_path):
    lock_dir = tmp_path / "lock"
    lock_dir.mkdir()
    (lock_dir / "package.json").write_text('{"dependencies": {}}\n')
    lock = {
        "packages": {
            "": {"name": "x"},
            "node_modules/@google/model-viewer": {
                "version": "4.4.0",
                "license": "Apache-2.0",
                "integrity": "sha512-abc",
            },
            "node_modules/three": {"version": "0.183.2", "license": "MIT"},
        }
    }
    (lock_dir / "package-lock.json").write_text(json.dumps(lock))
    return _npm(tmp_path), lock_dir, tmp_path / "build", tmp_path / "out"


def _npm(folder: Path) -> str:
    npm = folder / "npm"
    npm.write_text(f"#!{sys.executable}\n{FAKE_NPM}")
    npm.chmod(npm.stat().st_mode | stat.S_IXUSR)
    return str(npm)


def _viewer(lock_dir: Path, build: Path, out: Path) -> V.Vendoring:
    return dataclasses.replace(V.VIEWER, lock_dir=lock_dir, build=build, out=out)


def test_vendor_copies_the_bundle_and_every_licence(setup):
    npm, lock_dir, build, out = setup
    v = _viewer(lock_dir, build, out)
    V.vendor(npm, v)
    assert (out / "model-viewer-umd.min.js").read_text() == "/* bundle */\n"
    assert "model-viewer" in (out / "LICENSE").read_text()  # beside the bundle
    assert (
        out / "licenses" / "three.txt"
    ).read_text() == "licence of node_modules/three\n"
    third = (out / "THIRD_PARTY.md").read_text()
    assert (
        "| three | 0.183.2 | MIT |" in third
        and "| @google/model-viewer | 4.4.0 |" in third
    )
    meta = json.loads((out / "VENDORED.json").read_text())
    bundle = meta["files"]["model-viewer-umd.min.js"]
    assert bundle["version"] == "4.4.0" and bundle["integrity"] == "sha512-abc"
    assert meta["installed"] == {"@google/model-viewer": "4.4.0", "three": "0.183.2"}
    assert V.up_to_date(v)
    (lock_dir / "package-lock.json").write_text(
        (lock_dir / "package-lock.json").read_text().replace("0.183.2", "0.184.0")
    )
    assert not V.up_to_date(v)  # a new lock is vendored again


def test_a_failing_npm_or_a_missing_package_leaves_no_viewer(setup, monkeypatch):
    npm, lock_dir, build, out = setup
    v = _viewer(lock_dir, build, out)
    monkeypatch.setenv("FAKE_NPM_FAIL", "1")
    with pytest.raises(V.VendorError, match="npm ERR! network"):
        V.vendor(npm, v)
    assert not out.exists()
    monkeypatch.delenv("FAKE_NPM_FAIL")
    monkeypatch.setenv("FAKE_NPM_SKIP", "three")
    with pytest.raises(
        V.VendorError, match="three: in package-lock.json, not installed"
    ):
        V.vendor(npm, v)
    assert not out.exists()


def test_plots_vega_gets_its_monorepos_licence_and_optional_packages_may_be_absent(
    tmp_path, monkeypatch
):
    """vega's packages carry no LICENSE (the vega monorepo has one): the committed
    text is copied for them; an optional (platform) package npm skipped is listed."""
    lock_dir = tmp_path / "lock"
    (lock_dir / "licenses").mkdir(parents=True)
    (lock_dir / "licenses" / "vega.txt").write_text("BSD-3-Clause, vega\n")
    (lock_dir / "package.json").write_text('{"dependencies": {}}\n')
    pkgs = {
        "vega": {"version": "5.33.1", "license": "BSD-3-Clause", "fake": "vega/vega"},
        "vega-util": {"version": "1.17.4", "license": "BSD-3-Clause"}
        | {"fake": "vega/vega"},
        "vega-lite": {"version": "5.23.0", "license": "BSD-3-Clause"},
        "vega-embed": {"version": "6.29.0", "license": "BSD-3-Clause"},
        "tr46": {"version": "0.0.3", "license": "MIT", "fake": "a/tr46"},
        "@rollup/rollup-linux-x64-gnu": {"version": "4.71.1", "optional": True},
    }
    lock = {"packages": {"": {}} | {f"node_modules/{k}": m for k, m in pkgs.items()}}
    (lock_dir / "package-lock.json").write_text(json.dumps(lock))
    monkeypatch.setenv("FAKE_NPM_SKIP", "rollup-linux-x64-gnu")  # not this platform
    v = dataclasses.replace(
        V.PLOTS, lock_dir=lock_dir, build=tmp_path / "build", out=tmp_path / "out"
    )
    for name, path in v.files:  # the bundles (the fake npm writes model-viewer's only)
        f = v.build / "node_modules" / name / path
        f.parent.mkdir(parents=True)
        f.write_text(f"/* {name} */\n")
    out = V.vendor(_npm(tmp_path), v)
    assert sorted(p.name for p in out.glob("*.js")) == [
        "vega-embed.min.js",
        "vega-lite.min.js",
        "vega.min.js",
    ]
    assert (out / "LICENSE").read_text() == "BSD-3-Clause, vega\n"  # vega's
    assert (out / "licenses" / "vega-util.txt").read_text() == "BSD-3-Clause, vega\n"
    third = (out / "THIRD_PARTY.md").read_text()
    assert "| tr46 | 0.0.3 | MIT | (no licence file in the package) |" in third
    assert "| @rollup/rollup-linux-x64-gnu | 4.71.1 |" in third
    assert "(optional, not for this platform)" in third
    assert V.up_to_date(v)


def test_without_npm_make_viewer_warns_and_succeeds(monkeypatch, capsys):
    monkeypatch.setattr(V, "up_to_date", lambda v: False)
    monkeypatch.setattr(V.shutil, "which", lambda name: None)
    assert V.main([]) == 0
    err = capsys.readouterr().err
    assert "npm not found" in err and "loads Vega from a CDN" in err


def test_the_lock_pins_model_viewer_and_the_page_loads_what_is_vendored():
    lock = json.loads((V.VIEWER.lock_dir / "package-lock.json").read_text())
    package, bundle = V.VIEWER.files[0]
    mv = lock["packages"][f"node_modules/{package}"]
    assert mv["version"] == "4.4.0" and mv["integrity"].startswith("sha512-")
    assert ROOT / "reports" / VIEWER_SRC == V.VIEWER.out / Path(bundle).name


def test_the_plots_lock_pins_vega_and_the_template_loads_what_is_vendored():
    lock = json.loads((V.PLOTS.lock_dir / "package-lock.json").read_text())
    root = lock["packages"][""]["dependencies"]
    assert root == {"vega": "5.33.1", "vega-embed": "6.29.0", "vega-lite": "5.23.0"}
    template = (V.PLOTS.lock_dir / "template.html").read_text()
    for package, path in V.PLOTS.files:
        meta = lock["packages"][f"node_modules/{package}"]
        assert meta["version"] == root[package] and meta["integrity"].startswith("sha")
        # dvc_plots/index.html at the repository root -> reports/vendor/vega/
        src = f"../{V.PLOTS.out.relative_to(ROOT).as_posix()}/{Path(path).name}"
        assert f'<script src="{src}"></script>' in template
        assert f"cdn.jsdelivr.net/npm/{package}@{root[package]}" in template
    assert (
        (V.PLOTS.lock_dir / "licenses" / "vega.txt")
        .read_text()
        .startswith(
            "Copyright (c) 2015-2023, University of Washington Interactive Data Lab"
        )
    )
