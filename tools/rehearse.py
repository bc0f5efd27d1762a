"""Rehearse the researcher's path: real-format data through the whole DVC graph.

Usage::

    python -m tools.rehearse [--settings cub_n1,auto4_n4] [--dir DIR] [--epochs 2]
                             [--steps 1] [--batch 2] [--quirks all|none]

In a fresh copy of the repository (``DIR/repo``; a temporary folder by default) it
writes the real-format fixture datasets (:func:`pipeline.data.fixtures.write_fixtures`,
with the releases' known quirks) to ``DIR/datasets``, points ``data.real.*`` at them,
switches to the ``paper`` profile (256 px crops, the paper's texture size, real data)
with the fewest overrides that keep it short (epochs, steps per epoch, batch size, the
latency repeats), runs ``dvc repro`` and checks what a researcher would look at:

- every stage succeeded, and a second ``dvc repro`` has nothing to do;
- every table row of a setting that ran shows numbers and says "real data";
  rows of settings left out say why;
- every metric is finite; MLflow holds exactly one run per setting.

It prints the wall time, the disk used (data, models, DVC cache, MLflow artifacts) and
one table. ``make rehearse`` runs the whole graph (all settings); the test suite runs a
subset (one CUB and one multi-class Pascal3D+ setting, through subdivision).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from pipeline.config import PRESETS_FILE, load_presets, preset_values
from pipeline.data.fixtures import QUIRKS, write_fixtures
from pipeline.scalars import flat_numbers

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PRESETS = REPO / PRESETS_FILE
SUBSET = ("cub_n1", "auto4_n4")  # the CI subset: CUB, and 4 Pascal3D+ classes 3 -> 4
REAL = "real data"  # what the tables' "Ours on" column says for a real-data row


@dataclass(frozen=True)
class Rehearsal:
    """What a rehearsal ran and measured.

    Attributes:
        repo: the project copy it ran in.
        settings: the settings that trained.
        seconds: wall time of the first ``dvc repro``.
        disk: bytes per folder (``data``, ``models``, ``.dvc/cache``, ``mlartifacts``,
            ``datasets``: the fixture) and ``total``.
        problems: every failed check, one line each; empty = passed.
    """

    repo: Path
    settings: tuple[str, ...]
    seconds: float
    disk: dict[str, int]
    problems: list[str]


def _run(cmd: list[str], cwd: Path, env: dict, timeout: float = 7200) -> str:
    out = subprocess.run(
        cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    if out.returncode != 0:
        raise RuntimeError(
            f"{' '.join(cmd)} failed ({out.returncode}):\n"
            f"{out.stdout[-4000:]}\n{out.stderr[-6000:]}"
        )
    return out.stdout


def _copy_project(dst: Path) -> None:
    files = _run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        REPO,
        dict(os.environ),
    ).split()
    for f in files:
        src = REPO / f
        # generated results of this checkout stay behind: the rehearsal makes its own
        if src.is_file() and not f.startswith("reports/"):
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)


def rehearsal_params(
    raw: dict,
    data_real: dict,
    settings: tuple[str, ...] | None,
    epochs: int,
    steps: int,
    batch: int,
) -> dict:
    """``params.yaml`` (a parsed dict) for the rehearsal: the ``paper`` preset applied,
    ``data.real`` at the fixture, and the short schedule written into its sections.

    Args:
        raw: the repository's params.yaml (any preset applied: this applies ``paper``).
        data_real: the ``data.real`` section (``FixturePaths.data_real()``).
        settings: the settings to keep (None: all).
        epochs, steps, batch: ``train.epochs``, ``train.max_steps_per_epoch``,
            ``train.batch_size``.
    """
    raw = json.loads(json.dumps(raw))  # a deep copy of plain data
    for dotted, value in preset_values(load_presets(PRESETS), "paper").items():
        node = raw
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node[part]
        node[leaf] = value
    raw["profile"] = "paper"
    raw["data"]["real"] = {**raw["data"]["real"], **data_real}
    raw["train"] |= {
        "epochs": epochs,
        "max_steps_per_epoch": steps,
        "batch_size": batch,
        "num_workers": 0,
        "artifacts_every_epochs": 1,
    }
    raw["perf"]["latency_repeats"] = 2
    if settings is not None:
        unknown = sorted(set(settings) - set(raw["settings"]))
        if unknown:
            raise ValueError(
                f"unknown settings {unknown}; known: {sorted(raw['settings'])}"
            )
        kept = set(settings)
        # a kept scratch setting needs its twin (it may alias it)
        kept |= {raw["settings"][s]["twin"] for s in settings} - {None}
        raw["settings"] = {k: v for k, v in raw["settings"].items() if k in kept}
        raw["seeds"] = {  # the seed replicas of the kept settings (not rehearsed)
            k: v for k, v in raw["seeds"].items() if v["replica_of"] in kept
        }
        runs = {*raw["settings"], *raw["seeds"]}
        raw["descriptions"] = {
            k: v for k, v in raw["descriptions"].items() if k in runs
        }
    return raw


def _disk(path: Path) -> int:
    if not path.exists():
        return 0
    if path.is_file():
        return path.stat().st_size
    seen: set[int] = set()
    total = 0
    for p in path.rglob("*"):
        if p.is_file() and not p.is_symlink():
            st = p.stat()
            if st.st_ino not in seen:  # a hardlinked cache file counts once
                seen.add(st.st_ino)
                total += st.st_size
    return total


def check_results(repo: Path, settings: tuple[str, ...], env: dict) -> list[str]:
    """The rehearsal's checks on a reproduced project copy (module docstring)."""
    problems = []
    # the default pipeline (dvc.yaml); the seed replicas' (seeds/dvc.yaml) is not rehearsed
    status = json.loads(
        _run([str(BIN / "dvc"), "status", "--json", "dvc.yaml"], repo, env) or "{}"
    )
    if status:
        problems.append(f"dvc status after repro is not clean: {sorted(status)}")
    for name in settings:
        path = repo / "reports" / "metrics" / f"{name}.json"
        if not path.is_file():
            problems.append(f"{name}: no metrics file")
            continue
        m = json.loads(path.read_text())
        if "alias_of" in m:
            continue
        bad = [k for k, v in flat_numbers(m).items() if not math.isfinite(v)]
        if bad:
            problems.append(f"{name}: non-finite metrics {bad[:8]}")
    for csv_path in sorted((repo / "reports" / "tables").glob("*.csv")):
        problems += _table_problems(csv_path, settings)
    problems += _mlflow_problems(env["MLFLOW_TRACKING_URI"], settings)
    return problems


def _table_problems(csv_path: Path, settings: tuple[str, ...]) -> list[str]:
    import csv

    rows = list(csv.reader(csv_path.open()))
    if not rows or "Ours on" not in rows[0]:
        return []
    on = rows[0].index("Ours on")
    out = []
    for row in rows[1:]:
        where = row[on].strip()
        if where == "published":
            continue
        cells = [c.strip() for c in row[1:on]]
        if not all(cells):
            out.append(f"{csv_path.name}: empty cell in {row[0]!r}")
        if where == REAL:
            continue
        if where.startswith("synthetic"):
            out.append(f"{csv_path.name}: {row[0]!r} says {where!r} on real data")
    return out


def _mlflow_problems(uri: str, settings: tuple[str, ...]) -> list[str]:
    import mlflow

    mlflow.set_tracking_uri(uri)
    runs = mlflow.search_runs(search_all_experiments=True, output_format="list")
    count: dict[str, int] = {}
    for r in runs:
        s = r.data.tags.get("mcmr.setting")
        if s is not None:
            count[s] = count.get(s, 0) + 1
    return [
        f"MLflow: {count.get(s, 0)} runs for {s}, expected 1"
        for s in settings
        if count.get(s, 0) != 1
    ]


def rehearse(
    workdir: Path,
    settings: tuple[str, ...] | None = SUBSET,
    epochs: int = 2,
    steps: int = 1,
    batch: int = 2,
    quirks: tuple[str, ...] = QUIRKS,
    progress: bool = False,
) -> Rehearsal:
    """Run the rehearsal in ``workdir`` (module docstring); raises if a command fails.

    Args:
        workdir: a new or empty folder; ``repo/`` and ``datasets/`` go inside.
        settings: the settings to train (None: all of params.yaml).
        epochs, steps, batch: the short schedule (``train.*`` overrides).
        quirks: the fixture quirks to write (:data:`pipeline.data.fixtures.QUIRKS`).
        progress: stream ``dvc repro``'s output instead of capturing it.
    """
    workdir = Path(workdir).resolve()
    repo = workdir / "repo"
    repo.mkdir(parents=True)
    _copy_project(repo)
    paths = write_fixtures(workdir / "datasets", quirks=quirks)
    raw = yaml.safe_load((repo / "params.yaml").read_text())
    raw = rehearsal_params(raw, paths.data_real(), settings, epochs, steps, batch)
    (repo / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    env = {
        **os.environ,
        "PATH": f"{BIN}:{os.environ['PATH']}",
        "MLFLOW_TRACKING_URI": f"sqlite:///{repo / 'mlflow.db'}",
        "GIT_AUTHOR_NAME": os.environ.get("GIT_AUTHOR_NAME", "rehearsal"),
        "GIT_AUTHOR_EMAIL": os.environ.get(
            "GIT_AUTHOR_EMAIL", "rehearsal@example.invalid"
        ),
        "GIT_COMMITTER_NAME": os.environ.get("GIT_COMMITTER_NAME", "rehearsal"),
        "GIT_COMMITTER_EMAIL": os.environ.get(
            "GIT_COMMITTER_EMAIL", "rehearsal@example.invalid"
        ),
    }
    env.pop("MCMR_ARTIFACT_ROOT", None)
    env.pop("MCMR_PARAMS_TRACE", None)
    _run(["git", "init", "-q"], repo, env)
    _run(["git", "add", "-A"], repo, env)
    _run(["git", "commit", "-qm", "rehearsal"], repo, env)
    start = time.monotonic()
    if progress:
        subprocess.run([str(BIN / "dvc"), "repro"], cwd=repo, env=env, check=True)
    else:
        _run([str(BIN / "dvc"), "repro"], repo, env)
    seconds = time.monotonic() - start
    ran = tuple(raw["settings"])
    problems = check_results(repo, ran, env)
    out = _run([str(BIN / "dvc"), "repro"], repo, env)
    if "Running stage" in out:
        problems.append("a second dvc repro ran stages")
    disk = {
        "datasets": _disk(workdir / "datasets"),
        "data": _disk(repo / "data"),
        "models": _disk(repo / "models"),
        ".dvc/cache": _disk(repo / ".dvc" / "cache"),
        "mlartifacts": _disk(repo / "mlartifacts"),
    }
    disk["total"] = _disk(workdir)
    return Rehearsal(repo, ran, seconds, disk, problems)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--settings", default=",".join(SUBSET), help="comma list, or 'all'")
    ap.add_argument("--dir", default=None, help="work folder (default: a temp folder)")
    ap.add_argument("--keep", action="store_true", help="keep the temp folder")
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--steps", type=int, default=1, help="train.max_steps_per_epoch")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--quirks", default="all", choices=("all", "none"))
    a = ap.parse_args(argv)
    settings = None if a.settings == "all" else tuple(a.settings.split(","))
    workdir = Path(a.dir) if a.dir else Path(tempfile.mkdtemp(prefix="rehearse-"))
    quirks = QUIRKS if a.quirks == "all" else ()
    try:
        r = rehearse(
            workdir, settings, a.epochs, a.steps, a.batch, quirks, progress=True
        )
        print(f"rehearsal: {len(r.settings)} settings in {r.seconds / 60:.1f} min")
        for k, v in r.disk.items():
            print(f"  disk {k:12s} {v / 2**20:10.1f} MiB")
        table = r.repo / "reports" / "tables" / "table3_cub.md"
        if table.exists():
            print(table.read_text())
        for p in r.problems:
            print(f"problem: {p}")
        return 1 if r.problems else 0
    finally:
        if a.dir is None and not a.keep:
            shutil.rmtree(workdir, ignore_errors=True)
        elif a.dir is None:
            print(f"kept {workdir}")


if __name__ == "__main__":
    raise SystemExit(main())
