"""The whole DVC graph on the `tiny` profile, in a temporary copy of the repository.

Real `dvc repro` end to end: synthetic data, mask import, preprocessing, every
training setting, evaluation, tables and figures. Then checks that every table cell
has a number or a reason, that every figure exists, that a second repro is a no-op,
and that editing one setting marks only its own stages (plus the fan-in stages).
"""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.config import load_params
from pipeline.reports import FIGURE_KINDS, figure_name

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent

pytestmark = pytest.mark.slow


def _run(cmd, cwd, env, timeout=900):
    out = subprocess.run(
        cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, (
        f"{' '.join(cmd)} failed:\n{out.stdout[-4000:]}\n{out.stderr[-6000:]}"
    )
    return out.stdout


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    if shutil.which("git") is None or not (BIN / "dvc").exists():
        pytest.skip("needs git and dvc in the venv")
    dst = tmp_path_factory.mktemp("repro") / "repo"
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for f in files:
        src = ROOT / f
        if src.is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)
    env = {
        **os.environ,
        "PATH": f"{BIN}:{os.environ['PATH']}",
        "OMP_NUM_THREADS": "1",
        "MLFLOW_TRACKING_URI": f"sqlite:///{dst / 'mlflow.db'}",
        "GIT_AUTHOR_NAME": "ci",
        "GIT_AUTHOR_EMAIL": "ci@example.invalid",
        "GIT_COMMITTER_NAME": "ci",
        "GIT_COMMITTER_EMAIL": "ci@example.invalid",
    }
    env.pop("MCMR_ARTIFACT_ROOT", None)
    _run(["git", "init", "-q"], dst, env)
    _run([str(BIN / "python"), "-m", "pipeline", "profile", "tiny"], dst, env)
    _run(["git", "add", "-A"], dst, env)
    _run(["git", "commit", "-qm", "copy"], dst, env)
    _run([str(BIN / "dvc"), "repro"], dst, env, timeout=1500)
    return dst, env


def test_every_table_has_a_number_or_reason(repo):
    dst, _ = repo
    params = load_params(dst / "params.yaml")
    tables = sorted((dst / "reports" / "tables").glob("*.csv"))
    assert len(tables) >= 12
    for path in tables:
        rows = list(csv.reader(path.open()))
        assert len(rows) >= 2, path.name
        for row in rows[1:]:
            if path.stem == "table1_methods":
                continue
            assert all(c.strip() for c in row), (path.name, row)
    for name in params.settings:
        m = json.loads((dst / "reports" / "metrics" / f"{name}.json").read_text())
        assert "alias_of" in m or 0 <= m["mask_iou_pred_cam"] <= 1, name
    assert (dst / "reports" / "README.md").read_text().count("###") >= 12


def test_every_figure_exists(repo):
    dst, _ = repo
    params = load_params(dst / "params.yaml")
    figs = dst / "reports" / "figures"
    assert (figs / "synth_samples.png").stat().st_size > 1000
    for name in params.settings:
        for kind, _ in FIGURE_KINDS:
            assert (figs / figure_name(kind, name)).stat().st_size > 100, (kind, name)


def test_second_repro_is_noop_and_edits_are_local(repo):
    dst, env = repo
    status = json.loads(_run([str(BIN / "dvc"), "status", "--json"], dst, env) or "{}")
    assert status == {}, status
    text = (dst / "params.yaml").read_text()
    edited = text.replace(
        'description: "Table 4, 2 classes, 1 meanshape"',
        'description: "Table 4, 2 classes, 1 meanshape (edited)"',
    )
    assert edited != text
    (dst / "params.yaml").write_text(edited)
    status = json.loads(_run([str(BIN / "dvc"), "status", "--json"], dst, env) or "{}")
    (dst / "params.yaml").write_text(text)
    changed = set(status)
    assert {"train@aerocar_n1", "evaluate@aerocar_n1"} <= changed
    assert changed <= {
        "train@aerocar_n1",
        "evaluate@aerocar_n1",
        "tables",
        "figures",
    }, changed
