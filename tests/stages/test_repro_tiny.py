"""The whole DVC graph on the `tiny` profile, in a temporary copy of the repository
(the run of tests/stages/conftest.py, :func:`tiny_graph`).

Real `dvc repro` end to end: synthetic data, mask import, preprocessing, every
training setting, evaluation, tables and figures. Checks that every table cell
has a number or a reason, that every figure exists, that a second repro is a no-op,
that editing one setting marks only its own stages (plus the fan-in stages), that
editing library code marks the stages that import it, and that each stage's
``params:`` in dvc.yaml are exactly the keys it read (``MCMR_PARAMS_TRACE``).
"""

import csv
import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.config import load_params
from pipeline.reports import FIGURE_KINDS, figure_name, mask_sets
from pipeline.settings import base_settings
from tools.dvc_graph import (
    compare_params,
    expand_stages,
    import_closure,
    interpolate,
    leaf_keys,
    script_of,
    template_params,
)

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
def repo(tiny_graph):
    """(root, env) of the tiny graph's copy once both pipelines ran
    (tests/stages/conftest.py)."""
    tiny_graph.require_complete()
    return tiny_graph.root, tiny_graph.env


@pytest.fixture(scope="module")
def trace(tiny_graph) -> Path:
    """The keys of params.yaml each stage of the run read (``MCMR_PARAMS_TRACE``)."""
    return tiny_graph.trace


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
    for key in mask_sets(params):  # preprocessing's sample sheets
        assert (dst / "reports" / "samples" / f"{key}.png").stat().st_size > 1000, key
    for name in base_settings(params):  # seed replicas: in the tables only
        for kind, _ in FIGURE_KINDS:
            assert (figs / figure_name(kind, name)).stat().st_size > 100, (kind, name)


def test_second_repro_is_noop_and_edits_are_local(repo):
    dst, env = repo
    status = json.loads(_run([str(BIN / "dvc"), "status", "--json"], dst, env) or "{}")
    assert status == {}, status
    own = {"train@aerocar_n1", "evaluate@aerocar_n1"}
    # its seed replica trains it again (settings.aerocar_n1 is in the replica's
    # params): the seeds pipeline follows
    own |= {f"seeds/dvc.yaml:{g}@aerocar_n1-s1" for g in ("train", "evaluate")}
    own |= {"seeds/dvc.yaml:claims"}
    row = "aerocar_n1: {dataset: p3d, classes: [aeroplane, car],"
    changed = _status_after(
        dst, env, "params.yaml", row, row.replace("[aeroplane, car]", "[car]")
    )
    assert own <= changed <= own | {"tables", "figures", "report"}, changed
    # a description is printed by the report page only: nothing else reruns
    changed = _status_after(
        dst,
        env,
        "params.yaml",
        '"Table 4, 2 classes, 1 meanshape"',
        '"Table 4, 2 classes, 1 meanshape (edited)"',
    )
    assert changed == {"report"}, changed


def _groups(changed: set[str]) -> set[str]:
    return {name.split("@")[0] for name in changed}


def test_edits_outside_a_stage_inputs_rerun_nothing(repo):
    """Presets, the README, tests and benchmarks are no stage's input."""
    dst, env = repo
    for file, old, new in [
        # an inactive preset (the copy runs tiny) and the active one: presets are
        # applied to params.yaml by `python -m pipeline profile`, never read by a stage
        ("profiles.yaml", "  train.epochs: 500", "  train.epochs: 400"),
        ("profiles.yaml", "  train.epochs: 2", "  train.epochs: 3"),
    ]:
        assert _status_after(dst, env, file, old, new) == set(), (file, old)
    for file in ("README.md", "tests/test_config.py", "benchmarks/train_step.py"):
        assert _edit_code(dst, env, file) == set(), file


def test_a_key_reruns_exactly_its_readers(repo):
    dst, env = repo
    evaluates = {
        n for n in _stage_names(dst) if n.split(":")[-1].startswith("evaluate@")
    }
    trains = {n for n in _stage_names(dst) if n.split(":")[-1].startswith("train@")}
    # an evaluation protocol key: every evaluation, no training, not perf
    changed = _status_after(
        dst, env, "params.yaml", "  mask_threshold: 0.5", "  mask_threshold: 0.6"
    )
    assert changed == evaluates, changed ^ evaluates
    # the latency protocol: the perf stage alone
    changed = _status_after(
        dst, env, "params.yaml", "  latency_repeats: 3", "  latency_repeats: 4"
    )
    assert changed == {"perf"}, changed
    # a training key: every training (aliases too: they read their setting's keys)
    changed = _status_after(
        dst, env, "params.yaml", "  batch_size: 4", "  batch_size: 2"
    )
    assert changed == trains, changed ^ trains


def _stage_names(dst: Path) -> set[str]:
    """Every stage of both pipelines, as `dvc status` names them."""
    return {s.name for s in expand_stages(dst)}


def test_the_seeds_pipeline_decides_the_claims_over_its_seeds(repo):
    dst, _ = repo
    claims = json.loads((dst / "seeds" / "tables" / "claims.json").read_text())
    (two,) = [
        c
        for c in claims
        if c["claim"].startswith("2 classes: N meanshapes beat 1 on 3D")
    ]
    assert two["seeds"] == [0, 1] and two["ours_spread"]["n"] == 2
    assert two["decision"] in ("holds", "does not hold", "within noise"), two
    four = [c for c in claims if c["claim"].startswith("4 classes")]
    assert four and all(c["decision"] == "one seed: no decision" for c in four)
    text = (dst / "seeds" / "README.md").read_text()
    assert "aerocar_n2: " in text and "(n=2)" in text
    # the paper's tables show each setting's own run; their claims say n = 1
    root = json.loads((dst / "reports" / "tables" / "claims.json").read_text())
    assert all(c["decision"] in ("one seed: no decision", "not run") for c in root)
    # a replica's outputs live under seeds/, its run in its setting's experiment
    assert (dst / "seeds" / "models" / "aerocar_n2-s1" / "checkpoint.pt").is_file()
    assert not (dst / "models" / "aerocar_n2-s1").exists()
    m = json.loads((dst / "seeds" / "metrics" / "aerocar_n2-s1.json").read_text())
    assert m["seed_group"] == "aerocar_n2" and m["seed"] == 1


def _status_after(dst: Path, env: dict, file: str, old: str, new: str) -> set[str]:
    """The stages `dvc status` lists while ``file`` has ``old`` replaced by ``new``."""
    path = dst / file
    text = path.read_text()
    assert text.count(old) == 1, (file, old)
    path.write_text(text.replace(old, new))
    try:  # `dvc status` of both pipelines: an edit may reach the seeds pipeline too
        status = json.loads(
            _run([str(BIN / "dvc"), "status", "--json"], dst, env) or "{}"
        )
    finally:
        path.write_text(text)
    return set(status)


def _edit_code(dst: Path, env: dict, file: str) -> set[str]:
    text = (dst / file).read_text()
    return _status_after(dst, env, file, text, text + "\n# edited\n")


def test_editing_camera_py_marks_the_importers_and_their_consumers(repo):
    dst, env = repo
    changed = _edit_code(dst, env, "pipeline/geometry/camera.py")
    groups = {name.split("@")[0] for name in changed}
    assert {
        "import",
        "preprocess",
        "train",
        "evaluate",
        "figures",
    } <= groups, changed
    assert "import_masks" not in groups and "tables" not in groups, changed


def test_editing_the_tables_retrains_nothing(repo):
    dst, env = repo
    changed = _edit_code(dst, env, "pipeline/tables/fill.py")
    fan_ins = {"tables", "figures", "report", "seeds/dvc.yaml:claims"}
    assert "tables" in changed and changed <= fan_ins, changed


# Keys a stage reads only on a path the tiny graph does not take (it runs the
# synthetic data, no ImageNet / VGG weights): they count as read.
OTHER_PATHS = {
    # data.source: real (import@cub reads the CUB roots, import@p3d the Pascal3D+ one)
    "import": [
        "data.on_bad_record",
        "data.real.cub_images",
        "data.real.cub_annotations",
        "data.real.pascal_root",
    ],
    # data.source: real on p3d: the segmenter outputs and the ground-truth chain
    "import_masks": [
        "data.real.pascal_masks",
        "data.real.voc_root",
        "data.real.sbd_root",
        "data.real.cmr_masks",
    ],
    # loss.vgg_weights set: the perceptual term's weight
    "train": ["loss.${item.dataset}.percept"],
    "seeds/dvc.yaml:train": ["loss.${item.dataset}.percept"],
}
# Reads no foreach params list can declare yet, with the reason; each must still occur
# (when it no longer does, delete it here). Empty since the twin relation is declared in
# each setting (`twin:`) and checked at load.
KNOWN_UNDECLARED: dict[str, str] = {}


def _under(key: str, entry: str) -> bool:
    return key == entry or key.startswith(entry + ".")


def _stage_reads(stage, root: Path, trace: Path) -> list[str] | None:
    """The keys a stage read (its trace file, written by stages/common.py), plus its
    OTHER_PATHS keys; None when there is no trace."""
    path = trace / f"{'@'.join(stage.cmd.split(' -m ', 1)[1].split())}.json"
    if not path.is_file():
        return None
    read = json.loads(path.read_text())
    script = script_of(stage.cmd, root).relative_to(root).as_posix()
    code = "".join((root / f).read_text() for f in import_closure(script, root).files)
    for extra in OTHER_PATHS.get(stage.group, []):
        key = interpolate(extra, stage.local)
        assert key.rsplit(".", 1)[-1] in code, f"{stage.name}: nothing reads {key}"
        read.append(key)
    return read


def params_problems(root: Path, trace: Path) -> list[str]:
    """Each stage group's ``params:`` against the keys its stages read."""
    keys = leaf_keys(yaml.safe_load((root / "params.yaml").read_text()))
    problems: list[str] = []
    groups: dict[str, dict[str, tuple[list[str], list[str]]]] = {}
    known_seen = dict.fromkeys(KNOWN_UNDECLARED, False)
    for stage in expand_stages(root):
        read = _stage_reads(stage, root, trace)
        if read is None:
            problems.append(f"{stage.name}: no trace file (did the stage run?)")
            continue
        known = KNOWN_UNDECLARED.get(stage.group)
        if known:  # set aside: neither judged nor counted as reading a declared key
            kept = [
                r
                for r in read
                if not _under(r, known) or any(_under(r, d) for d in stage.params)
            ]
            known_seen[stage.group] |= len(kept) < len(read)
            read = kept
        groups.setdefault(stage.group, {})[stage.name] = (stage.params, read)
    for group, seen in known_seen.items():
        if not seen:
            problems.append(
                f"{group}: reads no undeclared {KNOWN_UNDECLARED[group]!r} "
                "any more: drop it from KNOWN_UNDECLARED"
            )
    for group, runs in groups.items():
        got = compare_params(template_params(group, root), runs, keys)
        for name, missing in got.undeclared.items():
            problems.append(f"{name}: reads {missing}, not in its params")
        if got.unread:
            problems.append(
                f"{group}: declares {got.unread}, read by none of its stages"
            )
        for entry, unread in got.over_declared.items():
            problems.append(f"{group}: declares {entry!r} but never reads {unread}")
    return problems


def test_params_lists_are_the_keys_each_stage_reads(repo, trace):
    dst, _ = repo
    problems = params_problems(dst, trace)
    assert not problems, "\n".join(problems)


def test_remote_round_trip_reproduces_nothing(repo, tmp_path):
    """Results travel: push to a local remote, clone afresh, pull; the clone's
    `dvc status` is clean and `dvc repro` runs no stage."""
    dst, env = repo
    dvc = str(BIN / "dvc")
    remote = tmp_path / "remote"
    _run([dvc, "remote", "add", "--local", "-d", "ci", str(remote)], dst, env)
    _run([dvc, "push", "-q"], dst, env, timeout=1200)
    _run(["git", "add", "-A"], dst, env)
    _run(["git", "commit", "-qm", "results"], dst, env)
    tracked = _run(["git", "ls-files", "reports"], dst, env).split()
    assert "reports/README.md" in tracked and any(
        f.startswith("reports/tables/table4") for f in tracked
    )
    assert any(f.startswith("reports/figures/") for f in tracked)
    assert not any(f.startswith("reports/eval/") for f in tracked)  # bulk: DVC only
    clone = tmp_path / "clone"
    _run(["git", "clone", "-q", str(dst), str(clone)], tmp_path, env)
    _run([dvc, "remote", "add", "--local", "-d", "ci", str(remote)], clone, env)
    _run([dvc, "pull", "-q"], clone, env, timeout=1200)
    status = json.loads(_run([dvc, "status", "--json"], clone, env) or "{}")
    assert status == {}, status
    out = _run([dvc, "repro"], clone, env)
    assert "Running stage" not in out, out


@pytest.mark.parametrize(
    "old, new, expect",
    [
        # a read key left out of a stage's params: its edits would not rerun the stage
        (
            "        - settings.${key}.masks\n        - settings.${key}.pretrained\n",
            "        - settings.${key}.pretrained\n",
            "reads ['settings.aerocar_n1.masks'], not in its params",
        ),
        (
            "preprocess.pad_factor, data.on_bad_record]",
            "preprocess.pad_factor]",
            "reads ['data.on_bad_record'], not in its params",
        ),
        # a declared key no stage of the group reads: its edits would rerun for nothing
        (
            "        - loss.flip_predictions\n",
            "        - loss.flip_predictions\n        - eval.mask_threshold\n",
            "train: declares ['eval.mask_threshold'], read by none of its stages",
        ),
    ],
)
def test_the_params_check_fails_on_one_missing_or_unread_key(
    repo, trace, tmp_path, old, new, expect
):
    dst, _ = repo
    copy = tmp_path / "copy"
    for f in ("params.yaml", "dvc.yaml"):
        (copy / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(dst / f, copy / f)
    for d in ("stages", "pipeline"):
        shutil.copytree(dst / d, copy / d)
    text = (copy / "dvc.yaml").read_text()
    assert text.count(old) == 1, old
    (copy / "dvc.yaml").write_text(text.replace(old, new))
    problems = params_problems(copy, trace)
    assert any(expect in p for p in problems), problems


def _lock_outs(root: Path) -> dict[str, dict[str, str]]:
    """``{stage: {out path: md5}}`` from dvc.lock."""
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    return {
        s: {o["path"]: o["md5"] for o in v.get("outs", [])} for s, v in lock.items()
    }


def _file_md5s(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): hashlib.md5(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _same(logged: str | None, recorded) -> bool:
    """MLflow's string of a param is the value dvc.lock records (a number: the same
    number, as the typed params give ``1800.0`` for the file's ``1800``)."""
    if logged == str(recorded):
        return True
    if isinstance(recorded, (int, float)) and not isinstance(recorded, bool):
        try:
            return float(logged) == float(recorded)
        except (TypeError, ValueError):
            return False
    return False


def test_mlflow_logs_the_params_dvc_recorded_into_the_run_named_in_the_model(repo):
    """The train run's params are dvc.lock's for that stage, key for key, and the
    evaluate stage logged into the run that ``models/<s>/mlflow_run.json`` names."""
    from mlflow.tracking import MlflowClient

    from pipeline.config import flatten

    dst, env = repo
    name = "aerocar_n1"
    lock = yaml.safe_load((dst / "dvc.lock").read_text())["stages"][f"train@{name}"]
    recorded = flatten(lock["params"]["params.yaml"])
    ref = json.loads((dst / "models" / name / "mlflow_run.json").read_text())
    run = MlflowClient(env["MLFLOW_TRACKING_URI"]).get_run(ref["run_id"])
    logged = run.data.params
    differ = {
        k: (logged.get(k), v)
        for k, v in recorded.items()
        if not _same(logged.get(k), v)
    }
    assert not differ, differ
    assert logged["train.batch_size"] == "4"  # the tiny preset, as params.yaml says
    assert "test.mask_iou_pred_cam" in run.data.metrics  # evaluate logged here


def test_a_key_changed_and_back_restores_from_the_run_cache(repo):
    """Training's run cache is on: undoing an edit checks the old model out."""
    dst, env = repo
    dvc, stage = str(BIN / "dvc"), "train@aerocar_n1"
    before = _file_md5s(dst / "models" / "aerocar_n1")
    path = dst / "params.yaml"
    text = path.read_text()
    assert text.count("  lr: 0.001\n") == 1
    path.write_text(text.replace("  lr: 0.001\n", "  lr: 0.0015\n"))
    try:
        out = _run([dvc, "repro", "--single-item", stage], dst, env)
        assert f"Running stage '{stage}'" in out, out
        assert _file_md5s(dst / "models" / "aerocar_n1") != before
    finally:
        path.write_text(text)
    out = _run([dvc, "repro", "--single-item", stage], dst, env)
    assert f"Stage '{stage}' is cached - skipping run, checking out outputs" in out, out
    assert "Running stage" not in out, out
    assert _file_md5s(dst / "models" / "aerocar_n1") == before
    assert not (dst / ".scratch" / "train" / "aerocar_n1").exists()
    status = json.loads(_run([dvc, "status", "--json"], dst, env) or "{}")
    assert status == {}, status


def test_a_stage_run_twice_gives_the_same_bytes(repo):
    """Same machine, same thread count: a forced rerun of a data, a train and an
    evaluate stage gives the locked hashes back, bit for bit. The one file that
    differs is the train stage's ``mlflow_run.json``: the new MLflow run it names.

    Runs last in this module: it rewrites one setting's model, which later tests
    would see as a change.
    """
    dst, env = repo
    before = _lock_outs(dst)
    name = "aerocar_n1"  # a setting that trains in tiny (index 0)
    model = dst / "models" / name
    files = _file_md5s(model)
    run = json.loads((model / "mlflow_run.json").read_text())
    dvc = str(BIN / "dvc")
    for stage in (
        "import@cub",
        "preprocess@cub-gt",
        f"train@{name}",
        f"evaluate@{name}",
    ):
        _run([dvc, "repro", "--force", "--single-item", stage], dst, env)
    after = _lock_outs(dst)
    for stage in ("import@cub", "preprocess@cub-gt", f"evaluate@{name}"):
        assert after[stage] == before[stage], stage
    again = _file_md5s(model)
    assert again.pop("mlflow_run.json") != files.pop("mlflow_run.json")
    assert again == files
    assert json.loads((model / "mlflow_run.json").read_text()) != run
    plots = f"reports/plots/{name}.json"
    assert after[f"train@{name}"][plots] == before[f"train@{name}"][plots]
