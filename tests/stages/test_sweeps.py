"""A sweep as DVC experiments, queued on top of the `tiny` graph's run
(tests/stages/conftest.py, :func:`tiny_graph`).

`dvc exp run --queue -S key=a,b <targets>` queues one experiment per value, and `dvc
queue start -j 2` runs them two at a time; `dvc exp show` then lists each with its
metrics, and MLflow holds one run per experiment and setting, tagged with the
experiment's name. The targets are two settings' evaluations, one a dataset (the swept
key reaches every training; the targets keep the queue to two).
"""

import json
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SETTINGS = ("auto4_n4", "cub_n1")
SWEEP = ("train.meanshape_lr_scale", (5.0, 20.0))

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
def swept(tiny_graph):
    """The tiny copy, its results committed as the baseline, after the queue ran."""
    tiny_graph.require_complete()
    dst, env = tiny_graph.root, tiny_graph.env
    dvc = str(BIN / "dvc")
    _run(["git", "add", "-A"], dst, env)
    _run(["git", "commit", "--allow-empty", "-qm", "baseline"], dst, env)
    key, values = SWEEP
    targets = [f"evaluate@{s}" for s in SETTINGS]
    _run(
        [dvc, "exp", "run", "--queue", "-S", f"{key}={','.join(map(str, values))}"]
        + targets,
        dst,
        env,
    )
    _run([dvc, "queue", "start", "-j", "2"], dst, env)
    try:
        deadline = time.monotonic() + 1500
        while time.monotonic() < deadline:
            status = _run([dvc, "queue", "status"], dst, env)
            if "Queued" not in status and "Running" not in status:
                break
            time.sleep(5)
        else:
            pytest.fail(f"the queue did not finish:\n{status}")
    finally:
        subprocess.run([dvc, "queue", "stop"], cwd=dst, env=env, capture_output=True)
    assert "Failed" not in status, status
    return dst, env


def _experiments(dst, env) -> list[dict]:
    rows = json.loads(_run([str(BIN / "dvc"), "exp", "show", "--json"], dst, env))
    base = next(r for r in rows if r["rev"] != "workspace")
    return [e["revs"][0] for e in base["experiments"] or []]


def test_exp_show_lists_each_experiment_with_its_metrics(swept):
    dst, env = swept
    exps = _experiments(dst, env)
    key, values = SWEEP
    section, name = key.split(".")
    got = {e["data"]["params"]["params.yaml"]["data"][section][name] for e in exps}
    assert got == set(values), exps
    for e in exps:
        metrics = e["data"]["metrics"]
        for setting in SETTINGS:
            m = metrics[f"reports/metrics/{setting}.json"]["data"]
            assert 0 <= m["mask_iou_pred_cam"] <= 1, (e["name"], setting)


def test_mlflow_has_one_run_per_experiment_and_setting(swept):
    dst, env = swept
    names = {e["name"] for e in _experiments(dst, env)}
    mlflow.set_tracking_uri(env["MLFLOW_TRACKING_URI"])
    runs = mlflow.search_runs(search_all_experiments=True, output_format="list")
    train = [
        r for r in runs if r.data.tags.get("mcmr.dvc_stage", "").startswith("train@")
    ]
    by_exp: dict[str, list[str]] = {}
    for r in train:
        exp = r.data.tags.get("mcmr.dvc_exp_name")
        by_exp.setdefault(exp, []).append(r.data.tags["mcmr.setting"])
    for name in names:
        assert sorted(by_exp.get(name, [])) == sorted(SETTINGS), (name, by_exp)
