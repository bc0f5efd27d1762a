"""Vendor the browser scripts of the two offline pages from npm (``make viewer``).

Usage: python -m tools.vendor_viewer [--force]

Each :class:`Vendoring` installs npm packages exactly as pinned by its lock
(``npm ci --ignore-scripts``: npm checks every tarball against the lock's sha512
integrity) into build/<name>/, then copies files of them into a folder of
reports/vendor/ (git-ignored, rebuilt on each machine):

- :data:`VIEWER`, the 3D viewer of reports/index.html: ``@google/model-viewer`` of
  tools/viewer/package-lock.json, its single-file classic-script build
  ``model-viewer-umd.min.js`` in reports/vendor/model-viewer/. The page needs a
  classic script: Chromium refuses ES modules (the package's ``model-viewer.min.js``)
  on a page opened from ``file://``. The bundle includes three.js, lit and
  gainmap-js, whose licence headers it keeps;
- :data:`PLOTS`, Vega for the ``dvc plots show`` / ``dvc plots diff`` page
  (tools/plots/template.html, ``plots.html_template`` in .dvc/config): the UMD
  builds ``vega.min.js``, ``vega-lite.min.js`` and ``vega-embed.min.js`` of
  tools/plots/package-lock.json in reports/vendor/vega/.

Beside the files: ``LICENSE`` (the first package's), ``licenses/<package>.txt`` and
``THIRD_PARTY.md`` (the licence of every package the lock installs: name, version,
SPDX id) and ``VENDORED.json`` (versions, hashes). A package whose tarball has no
licence file gets the committed text of its repository where the vendoring has one
(vega's packages: the vega monorepo's LICENSE, tools/plots/licenses/vega.txt).

Nothing is done for a folder that already matches its lock (``--force`` reinstalls).
Without ``npm`` it prints a warning and exits 0: the report page then shows its
tables, curves and figures and says that the viewer is missing; the plots page loads
DVC's CDN builds instead, and offline says what to run. Exit status 1: npm failed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from pipeline.atomic import atomic_dir, write_json

ROOT = Path(__file__).resolve().parents[1]
LOCK_FILES = ("package.json", "package-lock.json")
LICENSE_NAMES = ("LICENSE", "LICENSE.md", "LICENSE.txt", "license", "license.md")


@dataclass(frozen=True)
class Vendoring:
    """npm packages pinned by one lock, and the files of them a page loads.

    Attributes:
        name: what ``make viewer`` calls it (``viewer``, ``plots``).
        lock_dir: folder with package.json and package-lock.json (npm's own).
        build: the npm prefix (node_modules/ goes there).
        out: the vendored folder (replaced atomically).
        files: (package, path inside it) of each file copied to ``out``, under its
            own name; the first package's licence is ``out/LICENSE``.
        licence_texts: (repository as package.json names it, file under
            ``lock_dir``): the licence of a package of that repository whose tarball
            has no licence file.
        note: a line of THIRD_PARTY.md about the files.
    """

    name: str
    lock_dir: Path
    build: Path
    out: Path
    files: tuple[tuple[str, str], ...]
    licence_texts: tuple[tuple[str, str], ...] = ()
    note: str = ""


VIEWER = Vendoring(
    "viewer",
    ROOT / "tools" / "viewer",
    ROOT / "build" / "viewer",
    ROOT / "reports" / "vendor" / "model-viewer",
    (("@google/model-viewer", "dist/model-viewer-umd.min.js"),),
    note="`model-viewer-umd.min.js` is @google/model-viewer's single-file build; it "
    "bundles three.js,\nlit and gainmap-js (their licence headers are kept in the file).",
)
PLOTS = Vendoring(
    "plots",
    ROOT / "tools" / "plots",
    ROOT / "build" / "plots",
    ROOT / "reports" / "vendor" / "vega",
    (
        ("vega", "build/vega.min.js"),
        ("vega-lite", "build/vega-lite.min.js"),
        ("vega-embed", "build/vega-embed.min.js"),
    ),
    licence_texts=(("vega/vega", "licenses/vega.txt"),),
    note="The UMD builds of Vega, Vega-Lite and Vega-Embed, loaded by the `dvc plots` "
    "page\n(tools/plots/template.html). vega.min.js bundles the vega-* and d3-* "
    "packages below.",
)
VENDORINGS = (VIEWER, PLOTS)


class VendorError(RuntimeError):
    """npm failed or installed something unexpected (exit status 1)."""


def lock_digest(lock_dir: Path) -> str:
    """sha256 of package.json and package-lock.json: what a vendored copy is of."""
    h = hashlib.sha256()
    for name in LOCK_FILES:
        h.update((lock_dir / name).read_bytes())
    return h.hexdigest()


def up_to_date(v: Vendoring) -> bool:
    """Whether ``v.out`` holds the files vendored from the current lock."""
    stamp = v.out / "VENDORED.json"
    if not stamp.is_file():
        return False
    if not all((v.out / Path(f).name).is_file() for _, f in v.files):
        return False
    return json.loads(stamp.read_text()).get("lock_sha256") == lock_digest(v.lock_dir)


def vendor(npm: str, v: Vendoring) -> Path:
    """``npm ci`` the lock into ``v.build``, then copy the files and licences.

    Args:
        npm: the npm executable.
        v: what to install and copy where.

    Returns:
        ``v.out``.

    Raises:
        VendorError: npm failed, or a file or a locked package is missing (an
            optional package, npm's platform-specific kind, may be absent).
    """
    v.build.mkdir(parents=True, exist_ok=True)
    for name in LOCK_FILES:
        shutil.copyfile(v.lock_dir / name, v.build / name)
    cmd = [npm, "ci", "--ignore-scripts", "--no-audit", "--no-fund"]
    cmd += ["--prefix", str(v.build)]
    got = subprocess.run(cmd, capture_output=True, text=True)
    if got.returncode != 0:
        raise VendorError(f"{' '.join(cmd)} failed:\n{got.stdout}{got.stderr}")
    lock = json.loads((v.lock_dir / "package-lock.json").read_text())
    packages = {k: m for k, m in lock["packages"].items() if k}  # "" = the root
    sources = [v.build / "node_modules" / pkg / f for pkg, f in v.files]
    for src in sources:
        if not src.is_file():
            raise VendorError(f"{src}: not installed by npm ci")
    rows, installed, files = [], {}, {}
    with atomic_dir(v.out) as tmp:
        for (pkg, _), src in zip(v.files, sources):
            shutil.copyfile(src, tmp / src.name)
            meta = packages[f"node_modules/{pkg}"]
            files[src.name] = {
                "package": pkg,
                "version": meta.get("version"),
                "integrity": meta.get("integrity"),
                "sha256": hashlib.sha256(src.read_bytes()).hexdigest(),
            }
        (tmp / "licenses").mkdir()
        for key, meta in sorted(packages.items()):
            name = key.removeprefix("node_modules/")
            folder = v.build / key
            if not folder.is_dir():
                if meta.get("optional"):
                    rows.append(_row(name, meta, "(optional, not for this platform)"))
                    continue
                raise VendorError(f"{folder}: in package-lock.json, not installed")
            installed[name] = meta.get("version")
            lic = _licence(folder, v)
            dest = f"licenses/{name.replace('/', '__')}.txt"
            if lic is None:
                rows.append(_row(name, meta, "(no licence file in the package)"))
                continue
            shutil.copyfile(lic, tmp / dest)
            rows.append(_row(name, meta, f"[{dest}]({dest})"))
        first = v.files[0][0]
        first_lic = tmp / f"licenses/{first.replace('/', '__')}.txt"
        if not first_lic.is_file():
            raise VendorError(f"{first}: no licence file")
        shutil.copyfile(first_lic, tmp / "LICENSE")
        (tmp / "THIRD_PARTY.md").write_text(
            "# Vendored by tools/vendor_viewer.py (npm ci of "
            f"{_shown(v.lock_dir / 'package-lock.json')})\n\n"
            f"{v.note}\n\n"
            "| package | version | licence | text |\n|---|---|---|---|\n"
            + "\n".join(rows)
            + "\n"
        )
        write_json(
            tmp / "VENDORED.json",
            {
                "files": files,
                "lock_sha256": lock_digest(v.lock_dir),
                "installed": installed,
            },
        )
    return v.out


def _shown(path: Path) -> Path:
    """``path`` relative to the repository when it lies inside it."""
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


def _row(name: str, meta: dict, text: str) -> str:
    return f"| {name} | {meta.get('version')} | {meta.get('license')} | {text} |"


def _licence(folder: Path, v: Vendoring) -> Path | None:
    """The package's licence file, else its repository's committed text, else None."""
    for name in LICENSE_NAMES:
        if (folder / name).is_file():
            return folder / name
    repo = json.loads((folder / "package.json").read_text()).get("repository")
    repo = repo.get("url", "") if isinstance(repo, dict) else str(repo or "")
    for known, text in v.licence_texts:
        if repo == known or repo.removesuffix(".git").endswith(f"/{known}"):
            return v.lock_dir / text
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="reinstall even if up to date")
    args = ap.parse_args(argv)
    todo = []
    for v in VENDORINGS:
        if not args.force and up_to_date(v):
            print(f"{v.name}: {_shown(v.out)} is up to date")
        else:
            todo.append(v)
    if not todo:
        return 0
    npm = shutil.which("npm")
    if npm is None:
        print(
            "warning: npm not found, so reports/index.html has no 3D viewer (its tables, "
            "curves and figures work; it says so) and the `dvc plots` page loads Vega "
            "from a CDN. Install Node.js and npm, then `make viewer`.",
            file=sys.stderr,
        )
        return 0
    for v in todo:
        try:
            out = vendor(npm, v)
        except VendorError as e:
            print(f"error: {v.name}: {e}", file=sys.stderr)
            return 1
        print(
            f"{v.name}: vendored {', '.join(p for p, _ in v.files)} into {_shown(out)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
