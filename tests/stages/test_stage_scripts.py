"""Every stage script once, through DVC: a test a stage, of the `tiny` graph's run.

That run (tests/stages/conftest.py, :func:`tiny_graph`) launches each stage of both
pipelines alone, as ``dvc repro --single-item <stage>``, after the stages it depends
on. Each test here checks one stage: that its command ran (DVC ran it, rather than
restoring it from the run cache) and exited 0, and that every output it declares
exists. A stage whose upstream failed is skipped, naming that stage, so a broken stage
fails once, as itself, and the stages after it say why they did not run. The
whole-graph checks (a second repro is a no-op, edits rerun exactly their stages, the
params lists) are tests/stages/test_repro_tiny.py's.
"""

import contextlib
from pathlib import Path

import pytest
import yaml

from tests.stages.conftest import SEEDS_KEPT
from tools.dvc_graph import expand_stages

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow


def _stages() -> list[str]:
    """The stages of the tiny copy, in file order: every setting's, and the seeds
    pipeline's but those of the replicas it drops (the repository's params.yaml names
    them; the `tiny` preset keeps the settings)."""
    repo = yaml.safe_load((ROOT / "params.yaml").read_text())
    dropped = set(repo["seeds"]) - set(SEEDS_KEPT)
    return [s.name for s in expand_stages() if s.local.get("key") not in dropped]


STAGES = _stages()


@pytest.fixture(scope="module")
def declared(tiny_graph) -> dict[str, list[Path]]:
    """stage -> the outputs it declares (outs, metrics, plots), from DVC's own index."""
    from dvc.repo import Repo

    root = tiny_graph.root
    # stage.addressing is relative to the working directory: `dvc repro`'s names
    with contextlib.chdir(root), Repo(str(root)) as repo:
        return {
            s.addressing: [Path(o.fs_path) for o in s.outs] for s in repo.index.stages
        }


def test_the_run_planned_every_stage_of_both_pipelines(tiny_graph, declared):
    assert set(tiny_graph.stages) == set(STAGES), set(tiny_graph.stages) ^ set(STAGES)
    assert set(declared) == set(STAGES), set(declared) ^ set(STAGES)


@pytest.mark.parametrize("stage", STAGES)
def test_the_stage_runs(tiny_graph, declared, stage):
    got = tiny_graph.stages.get(stage)
    assert got is not None, f"{stage}: not in the run's plan:\n{tiny_graph.output}"
    if got["state"] == "skipped":
        pytest.skip(f"upstream stage {got['needs']} failed")
    log = tiny_graph.root / got["log"] if "log" in got else None
    text = log.read_text(errors="replace") if log and log.exists() else ""
    assert got["state"] == "done", f"{stage}: {got['state']}; its log:\n{text[-6000:]}"
    assert got["outcome"] == "ran", f"{stage}: {got['outcome']}:\n{text[-2000:]}"
    missing = [
        o.relative_to(tiny_graph.root).as_posix()
        for o in declared[stage]
        if not o.exists()
    ]
    assert not missing, f"{stage}: declared outs missing: {missing}"
