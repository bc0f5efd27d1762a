"""stages.tracking.provenance: the git and DVC-experiment tags of a run."""

import os
import subprocess
import sys

from stages.tracking import provenance, runs
from stages.tracking.store import REPO


def test_changed_files_skip_pipeline_outputs():
    porcelain = "\0".join(
        [
            " M pipeline/train.py",
            "?? notes.txt",
            "M  dvc.lock",  # DVC writes it after each stage
            " M reports/metrics/cub_n1.json",
            "?? models/cub_n1/",
            "R  stages/new.py",
            "stages/old.py",  # the rename's source: a separate field
            "",
        ]
    )
    got = provenance.changed_files(porcelain)
    assert got == ("notes.txt", "pipeline/train.py", "stages/new.py")


def _git(cwd, *args):
    import subprocess

    subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True)


def test_git_state_dirty_only_for_code_and_params(tmp_path, monkeypatch):
    """A run started during `dvc repro` (dvc.lock and outputs change as it goes) is
    not dirty; an edited or new source file, or params.yaml, is."""
    repo = tmp_path / "repo"
    (repo / "stages").mkdir(parents=True)
    (repo / "stages" / "train.py").write_text("x = 1\n")
    (repo / "dvc.lock").write_text("schema: '2.0'\n")
    (repo / "params.yaml").write_text("a: 1\n")
    _git(repo, "init", "-q")
    _git(repo, "add", "-A")
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@x.invalid"}
    env |= {"GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@x.invalid"}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    _git(repo, "commit", "-qm", "c")
    monkeypatch.setattr(provenance, "REPO", repo)
    clean = provenance.git_state()
    assert len(clean.commit) == 40 and clean.dirty is False and clean.changed == ()
    (repo / "dvc.lock").write_text("schema: '2.0'\nstages: {}\n")
    (repo / "reports" / "metrics").mkdir(parents=True)
    (repo / "reports" / "metrics" / "s.json").write_text("{}")
    assert provenance.git_state().dirty is False
    (repo / "params.yaml").write_text("a: 2\n")  # dvc exp run -S a=2
    (repo / "stages" / "extra.py").write_text("")
    state = provenance.git_state()
    assert state.dirty is True
    assert state.changed == ("params.yaml", "stages/extra.py")
    assert state.commit == clean.commit


def test_git_state_outside_git(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "REPO", tmp_path)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    assert provenance.git_state() == provenance.GitState("unknown", None, ())


def test_provenance_tags_of_a_dvc_experiment(monkeypatch):
    state = provenance.GitState("c0ffee", True, ("params.yaml",))
    monkeypatch.setattr(provenance, "git_state", lambda: state)
    env = {"DVC_EXP_NAME": "lr-002", "DVC_EXP_BASELINE_REV": "ba5e"}
    assert provenance.provenance_tags("train", False, env) == {
        "mcmr.git_dirty": "true",
        "mcmr.git_changed": "params.yaml",
        "mcmr.dvc_exp_name": "lr-002",
        "mcmr.dvc_exp_baseline": "ba5e",
    }
    # evaluate reopening the train run: its own keys, the creator's stay
    assert provenance.provenance_tags("evaluate", True, env) == {
        "mcmr.evaluate_git_dirty": "true",
        "mcmr.evaluate_git_changed": "params.yaml",
        "mcmr.evaluate_dvc_exp_name": "lr-002",
        "mcmr.evaluate_dvc_exp_baseline": "ba5e",
    }
    plain = provenance.GitState("c0ffee", False, ())
    monkeypatch.setattr(provenance, "git_state", lambda: plain)
    assert provenance.provenance_tags("train", False, {}) == {
        "mcmr.git_dirty": "false",
    }


def test_run_carries_commit_dirty_and_dvc_experiment(store, monkeypatch):
    client, _ = store
    monkeypatch.setenv("DVC_EXP_NAME", "exp-abc12")
    monkeypatch.setenv("DVC_EXP_BASELINE_REV", "f" * 40)
    with runs.stage_run("t_prov", "s", "train@s", "ggg777", setting="s") as m:
        run_id = m.active_run().info.run_id
    monkeypatch.setenv("DVC_EXP_NAME", "exp-def34")  # evaluate in a later experiment
    with runs.stage_run(
        "t_prov", "s", "evaluate@s", "ggg777", setting="s", run_id=run_id
    ):
        pass
    tags = client.get_run(run_id).data.tags
    state = provenance.git_state()
    assert tags["mlflow.source.git.commit"] == state.commit
    assert tags["mcmr.git_dirty"] == str(state.dirty).lower()
    assert tags["mcmr.dvc_exp_name"] == "exp-abc12"
    assert tags["mcmr.dvc_exp_baseline"] == "f" * 40
    assert tags["mcmr.evaluate_dvc_exp_name"] == "exp-def34"
    assert tags["mcmr.evaluate_git_dirty"] == str(state.dirty).lower()
    # pytest's sys.argv[0] lies in .venv/, which git ignores: MLflow's git run context
    # resolves no commit, stage_run sets the checkout's
    assert "mlflow.source.git.branch" not in tags


PROBE = """\
from stages.tracking.runs import stage_run

with stage_run("t_git_context", "s", "train@s", "h1", setting="s") as m:
    print(m.active_run().info.run_id)
"""


def test_python_m_entry_point_gets_mlflows_git_context(store, tmp_path):
    """A stage runs as ``python -m stages.<stage>``: sys.argv[0] is the module's file,
    so MLflow's git run context finds its checkout and sets the standard tags. Here
    the entry point is in a checkout of its own, whose commit differs from this
    one's (which stage_run would set)."""
    client, _ = store
    probe = tmp_path / "probe"
    (probe / "entry").mkdir(parents=True)
    (probe / "entry" / "__init__.py").write_text("")
    (probe / "entry" / "main.py").write_text(PROBE)
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    env |= {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@x.invalid"}
    env |= {"GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@x.invalid"}
    for args in (["init", "-q", "-b", "probe"], ["add", "-A"], ["commit", "-qm", "p"]):
        subprocess.run(["git", *args], cwd=probe, env=env, check=True)
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=probe, capture_output=True, text=True
    ).stdout.strip()
    out = subprocess.run(
        [sys.executable, "-m", "entry.main"],
        cwd=probe,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    tags = client.get_run(out.stdout.split()[-1]).data.tags
    assert tags["mlflow.source.name"] == str(probe / "entry" / "main.py")
    assert tags["mlflow.source.git.commit"] == head
    assert tags["mlflow.source.git.branch"] == "probe"
    assert tags["mcmr.git_commit"] != head  # this checkout's, from stage_run
