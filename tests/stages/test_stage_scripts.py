"""Every stage script once, through DVC, on a prepared `tiny` workspace: a test a stage.

The workspace is a temporary copy of the repository's files at the `tiny` preset, its
``settings:`` cut to the fewest that still take every stage script down every code
path (:data:`SETTINGS_KEPT`), its ``seeds:`` to one replica (:data:`SEEDS_KEPT`), and
every other section keyed by their names (``descriptions:``) with them. Each test runs
one stage with ``dvc repro --single-item``, in the graph's order (the root dvc.yaml,
then seeds/dvc.yaml), and checks that it exits 0 and that every output it declares
exists. A stage whose upstream stage did not pass is skipped, naming that
stage, so a broken stage fails once, as itself, and the stages after it say why they
did not run. The whole-graph checks (a second repro is a no-op, edits rerun exactly
their stages, the params lists) are tests/stages/test_repro_tiny.py's.
"""

import contextlib
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.config import load_params
from pipeline.settings import PERF_SETTING, alias_of
from tests.stages._workspace import copy_repository, require_git_and_dvc, stage_env
from tools.dvc_graph import expand_stages

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent

pytestmark = pytest.mark.slow

# One Pascal3D+ setting on PointRend masks that the perf stage also measures
# (PERF_SETTING), its `*_scratch` twin (the alias path of train and evaluate), and one
# CUB setting. No Mask R-CNN setting: import_masks@p3d-maskrcnn and
# preprocess@p3d-maskrcnn run for every mask set of dvc.yaml, and training reads every
# mask set the same way.
SETTINGS_KEPT = ("auto4_n4", "auto4_n4_scratch", "cub_n1")
SEEDS_KEPT = ("auto4_n4-s1",)  # one replica: seeds/dvc.yaml's train, evaluate, claims


def _kept_stages() -> list[str]:
    """The stages of the cut workspace, in file order: those of no dropped setting or
    replica (the repository's params.yaml names them)."""
    repo = yaml.safe_load((ROOT / "params.yaml").read_text())
    kept = {*SETTINGS_KEPT, *SEEDS_KEPT}
    dropped = (set(repo["settings"]) | set(repo["seeds"])) - kept
    return [s.name for s in expand_stages() if s.local.get("key") not in dropped]


STAGES = _kept_stages()


def _run(cmd, cwd, env, timeout=300):
    return subprocess.run(
        cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def _check(cmd, cwd, env):
    out = _run(cmd, cwd, env)
    assert out.returncode == 0, f"{' '.join(cmd)}:\n{out.stdout}\n{out.stderr}"


def _keep_entries(path: Path, section: str, keep: tuple[str, ...]) -> None:
    """Drop the entries of a top-level mapping of params.yaml but ``keep``.

    An entry is a line indented by two spaces (``  name: {...``) and the lines
    indented deeper that continue it; the section ends at the next line that is not
    indented (a comment, a blank line or another section).
    """
    lines = path.read_text().splitlines(keepends=True)
    start = lines.index(f"{section}:\n") + 1
    end = next(
        (i for i in range(start, len(lines)) if not lines[i].startswith("  ")),
        len(lines),
    )
    out, name = [], None
    for line in lines[start:end]:
        if not line.startswith("   "):
            name = line.split(":")[0].strip()
        if name in keep:
            out.append(line)
    found = {ln.split(":")[0].strip() for ln in out if not ln.startswith("   ")}
    assert found == set(keep), (section, found)
    path.write_text("".join(lines[:start] + out + lines[end:]))


def _cut(path: Path, keep: tuple[str, ...]) -> None:
    """Keep only the settings and seed replicas ``keep`` in each top-level section
    of params.yaml keyed by their names (``settings:``, ``seeds:`` and any other)."""
    raw = yaml.safe_load(path.read_text())
    names = set(raw["settings"]) | set(raw["seeds"])
    for section, value in raw.items():
        if isinstance(value, dict) and value and set(value) <= names:
            _keep_entries(path, section, tuple(n for n in value if n in keep))


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """(root, env, {stage: (upstream stages, declared outs)}) of the cut copy."""
    require_git_and_dvc()
    dst = tmp_path_factory.mktemp("stages") / "repo"
    copy_repository(dst)
    env = stage_env(dst)
    _check(["git", "init", "-q"], dst, env)
    _check([str(BIN / "python"), "-m", "pipeline", "profile", "tiny"], dst, env)
    _cut(dst / "params.yaml", SETTINGS_KEPT + SEEDS_KEPT)
    _check(["git", "add", "-A"], dst, env)
    _check(["git", "commit", "-qm", "copy"], dst, env)
    return dst, env, _graph(dst)


def _graph(root: Path) -> dict[str, tuple[list[str], list[Path]]]:
    """Each stage's direct upstream stages and declared outs, from DVC's own index."""
    from dvc.repo import Repo

    # stage.addressing is relative to the working directory: `dvc repro`'s names
    with contextlib.chdir(root), Repo(str(root)) as repo:
        graph = repo.index.graph  # an edge goes from a stage to one it depends on
        return {
            s.addressing: (
                sorted(u.addressing for u in graph.successors(s)),
                [Path(o.fs_path) for o in s.outs],
            )
            for s in graph.nodes
        }


@pytest.fixture(scope="module")
def results() -> dict[str, str]:
    """stage -> "passed", "failed" or "skipped", as the tests below go."""
    return {}


def test_the_cut_params_load_and_keep_each_code_path(workspace):
    dst, _, _ = workspace
    params = load_params(dst / "params.yaml")
    assert params.profile == "tiny"
    assert set(params.settings) == set(SETTINGS_KEPT)
    assert set(params.seeds) == set(SEEDS_KEPT)
    assert PERF_SETTING in params.settings
    assert {s.dataset for s in params.settings.values()} == {"p3d", "cub"}
    assert alias_of("auto4_n4_scratch", params) == "auto4_n4"


def test_the_stages_are_dvcs_in_the_graphs_order(workspace):
    _, _, graph = workspace
    assert set(STAGES) == set(graph), set(STAGES) ^ set(graph)
    for i, name in enumerate(STAGES):
        later = set(graph[name][0]) - set(STAGES[:i])
        assert not later, f"{name} runs before its upstream {sorted(later)}"


@pytest.mark.parametrize("stage", STAGES)
def test_the_stage_runs(workspace, results, stage):
    dst, env, graph = workspace
    assert stage in graph, f"{stage}: not a stage of the workspace's DVC graph"
    upstream, outs = graph[stage]
    for up in upstream:
        if results.get(up) != "passed":
            results[stage] = "skipped"
            pytest.skip(f"upstream stage {up} {results.get(up, 'did not run')}")
    results[stage] = "failed"
    out = _run([str(BIN / "dvc"), "repro", "--single-item", stage], dst, env)
    assert out.returncode == 0, (
        f"dvc repro {stage} exited {out.returncode}:\n"
        f"{out.stdout[-4000:]}\n{out.stderr[-6000:]}"
    )
    assert f"Running stage '{stage}'" in out.stdout, out.stdout
    missing = [o.relative_to(dst).as_posix() for o in outs if not o.exists()]
    assert not missing, f"{stage}: declared outs missing: {missing}"
    results[stage] = "passed"
