"""dvc.yaml against the code: each stage's ``deps:`` cover exactly what it imports.

For every stage of dvc.yaml and seeds/dvc.yaml (expanded by
:func:`tools.dvc_graph.expand_stages`), the script its ``cmd`` runs and every
repository module that script imports, transitively, must lie under one of the stage's
deps, and no code dep may be stale (:func:`tools.dvc_graph.deps_problems`); the
closure stops at MLflow-only code (``MLFLOW_ONLY``), which no stage lists. Then a few
edits that must rerun, or must not rerun, given stages. The helpers' own tests are in
tests/tools/test_dvc_graph.py.
"""

import pytest
import yaml

from tools.dvc_graph import (
    MLFLOW_ONLY,
    ROOT,
    Stage,
    covered,
    deps_problems,
    expand_stages,
    import_closure,
    script_of,
)

STAGES = expand_stages()


@pytest.mark.parametrize("stage", STAGES, ids=[s.name for s in STAGES])
def test_deps_cover_the_import_closure_and_nothing_stale(stage):
    problems = deps_problems(stage)
    assert not problems, "\n".join(problems)


def _stages(group: str) -> list[Stage]:
    found = [s for s in STAGES if s.group == group]
    assert found, f"dvc.yaml has no {group!r} stage (update this test)"
    return found


def _existing(path: str) -> str:
    assert (ROOT / path).is_file(), f"{path} moved: update this test"
    return path


def test_editing_the_tables_retrains_nothing():
    tables = _existing("pipeline/tables/fill.py")
    hit = [
        s.name
        for g in ("train", "evaluate")
        for s in _stages(g)
        if covered(tables, s.deps)
    ]
    assert not hit, f"{tables} is in the deps of {hit}"


def test_editing_how_runs_are_tracked_reruns_nothing():
    describe = _existing("stages/tracking/describe.py")
    for s in STAGES:
        assert not covered(describe, s.deps), f"{describe} is in the deps of {s.name}"
    for g in ("train", "evaluate"):
        for s in _stages(g):
            script = script_of(s.cmd).relative_to(ROOT).as_posix()
            full = import_closure(script, ROOT, ())  # the closure without the stop
            assert covered(describe, full.files), f"{s.name}: update this test"
            assert not any(
                covered(f, MLFLOW_ONLY) for f in import_closure(script).files
            )


def test_editing_camera_py_reruns_the_importers():
    camera = _existing("pipeline/geometry/camera.py")
    for group in ("import", "preprocess"):
        for s in _stages(group):
            assert covered(camera, s.deps), f"{s.name}: {camera} is not in its deps"


def test_the_tables_are_a_dep_of_the_tables_stage_only_among_the_fan_ins():
    tables = _existing("pipeline/tables/fill.py")
    assert covered(tables, _stages("tables")[0].deps)
    for group in ("import", "import_masks", "preprocess"):
        assert not any(covered(tables, s.deps) for s in _stages(group)), group


# DVC saves no run cache for a stage with a plain `cache: false` out (metrics and plots
# excepted: `Stage.run`, dvc/stage/__init__.py) nor with a persist one (`_can_hash`)
RUN_CACHED = ("import", "import_masks", "preprocess", "train", "evaluate")


@pytest.mark.parametrize("dvcfile", ["dvc.yaml", "seeds/dvc.yaml"])
def test_the_trainings_and_what_they_need_keep_the_run_cache(dvcfile):
    stages = yaml.safe_load((ROOT / dvcfile).read_text())["stages"]
    checked = 0
    for name in RUN_CACHED:
        if name not in stages:
            continue
        checked += 1
        body = stages[name].get("do", stages[name])
        for out in body.get("outs", []):
            path, opts = next(iter(out.items())) if isinstance(out, dict) else (out, {})
            assert opts.get("cache", True) and not opts.get("persist"), (name, path)
    assert checked, f"{dvcfile}: none of {RUN_CACHED} (update this test)"
