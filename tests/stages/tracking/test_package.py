"""stages/tracking/ is MLflow-only: it writes nothing under data/, models/, reports/.

tests/test_dvc_graph.py leaves it out of every stage's deps (``MLFLOW_ONLY`` of
tools/dvc_graph.py) on that ground. Two checks: the package's source has no call that
writes a file (:func:`file_writes`), and a train + evaluate + tables sequence of its
calls, run in a DVC workspace, leaves every file and folder under the DVC-tracked roots
as it was.
"""

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

from stages.tracking import describe, dvc_outputs, runs
from tools.dvc_graph import MLFLOW_ONLY, ROOT

TRACKED_ROOTS = ("data", "models", "reports")
# Calls that write files: methods of pathlib and of the project's writers, by name;
# os and shutil functions, by module.
WRITERS = {
    "write_text", "write_bytes", "mkdir", "touch", "unlink", "rmdir", "rename",
    "symlink_to", "hardlink_to", "write_json", "write_npz", "atomic_write_text",
    "atomic_dir", "save", "savez", "savez_compressed",
}  # fmt: skip
OS_WRITES = {"makedirs", "mkdir", "remove", "unlink", "rename", "replace", "rmdir"}


def _write_call(call: ast.Call) -> str | None:
    f = call.func
    if isinstance(f, ast.Name) and f.id == "open":
        mode = call.args[1] if len(call.args) > 1 else None
        mode = next((k.value for k in call.keywords if k.arg == "mode"), mode)
        if mode is None or (
            isinstance(mode, ast.Constant) and set(mode.value) <= set("rbt")
        ):
            return None
        return f"open(..., {ast.unparse(mode)})"
    if not isinstance(f, ast.Attribute):
        return None
    owner = f.value.id if isinstance(f.value, ast.Name) else None
    if owner == "shutil" or (owner == "os" and f.attr in OS_WRITES):
        return f"{owner}.{f.attr}"
    if owner not in ("os", "shutil") and f.attr in WRITERS:
        return f".{f.attr}()"
    return None


def file_writes(source: str) -> list[str]:
    """``line: call`` of each place in Python ``source`` that writes a file: an
    ``open`` in a mode other than reading, a writer method (:data:`WRITERS`), an
    ``os`` / ``shutil`` file operation, an import of ``pipeline.atomic``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module == "pipeline.atomic":
            found.append((node.lineno, "import pipeline.atomic"))
        elif isinstance(node, ast.Call) and (what := _write_call(node)):
            found.append((node.lineno, what))
    return [f"{line}: {what}" for line, what in sorted(found)]


# The one writer allowed: the MLflow store's own lock file, beside the SQLite database
# (the repository root's mlflow.db by default; tests/stages/tracking/test_store.py).
STORE_WRITER = (Path("stages/tracking/store.py"), "use_store")


def _lines_of(path: Path, function: str) -> range:
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.FunctionDef) and node.name == function:
            return range(node.lineno, node.end_lineno + 1)
    raise AssertionError(f"{path}: no function {function}: update STORE_WRITER")


def test_the_package_has_no_file_writes():
    files = [p for d in MLFLOW_ONLY for p in sorted((ROOT / d).rglob("*.py"))]
    assert any(p.name == "runs.py" for p in files), "MLFLOW_ONLY moved: update"
    allowed = _lines_of(ROOT / STORE_WRITER[0], STORE_WRITER[1])
    problems = [
        f"{p.relative_to(ROOT)}:{w}"
        for p in files
        for w in file_writes(p.read_text())
        if not (
            p.relative_to(ROOT) == STORE_WRITER[0] and int(w.split(":")[0]) in allowed
        )
    ]
    assert not problems, "\n".join(problems)


def test_file_writes_finds_each_kind_of_write():
    source = textwrap.dedent(
        """\
        import os, shutil
        from pipeline.atomic import write_json
        open("a.txt").read()
        open(p, "rb")
        open(p, "w")
        open(p, mode="a")
        Path("x").write_text("t")
        out.mkdir(parents=True)
        os.replace(a, b)
        os.environ.get("A")
        shutil.copy(a, b)
        "text".replace("a", "b")
        """
    )
    assert [w.split(": ", 1)[1] for w in file_writes(source)] == [
        "import pipeline.atomic",
        "open(..., 'w')",
        "open(..., 'a')",
        ".write_text()",
        ".mkdir()",
        "os.replace",
        "shutil.copy",
    ]


def _snapshot(root: Path) -> dict[str, tuple]:
    """Every file and folder under the tracked roots: (inode, size, mtime, mode)."""
    out = {}
    for top in TRACKED_ROOTS:
        for p in [root / top, *(root / top).rglob("*")]:
            st = p.lstat()
            out[p.relative_to(root).as_posix()] = (
                st.st_ino,
                st.st_size,
                st.st_mtime_ns,
                st.st_mode,
            )
    return out


def test_a_stages_tracking_leaves_the_dvc_outputs_as_they_were(
    store, tmp_path, monkeypatch
):
    """Train (dataset, checkpoint pointer, run reference), evaluate (reopening the
    run), tables (descriptions) in a DVC workspace whose outputs are in place."""
    work = tmp_path / "work"
    data = work / "data" / "preprocessed" / "cub-gt"
    data.mkdir(parents=True)
    (data / "crops.npy").write_bytes(bytes(range(256)) * 16)
    model = work / "models" / "cub_n1"
    model.mkdir(parents=True)
    (model / "checkpoint.pt").write_bytes(b"\x07" * 5000)
    (work / "reports" / "metrics").mkdir(parents=True)
    (work / "reports" / "metrics" / "cub_n1.json").write_text('{"iou": 0.5}\n')
    monkeypatch.setenv("DVC_SITE_CACHE_DIR", str(tmp_path / "dvc_site"))
    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    subprocess.run(
        [sys.executable, "-m", "dvc", "init", "--no-scm", "-q"], cwd=work, check=True
    )
    (model / runs.RUN_REF_FILE).write_text('{"run_id": "0"}')  # train writes it
    monkeypatch.chdir(work)
    before = _snapshot(work)
    with runs.stage_run(
        "table3", "cub_n1", "train@cub_n1", "d1", setting="cub_n1"
    ) as m:
        dvc_outputs.log_input_data(m, Path("data/preprocessed/cub-gt"), "train")
        dvc_outputs.log_checkpoint(m, Path("models/cub_n1/checkpoint.pt"), "train@x")
        ref = runs.active_run_ref()
    assert runs.read_run_ref(model) == {"run_id": "0"}
    with runs.stage_run(
        "table3", "cub_n1", "evaluate@cub_n1", "d1", run_id=ref["run_id"]
    ) as m:
        dvc_outputs.log_input_data(m, Path("data/preprocessed/cub-gt"), "eval")
    with runs.stage_run("tables", "tables", "tables", "d1") as m:
        dvc_outputs.log_input_data(m, Path("reports/metrics"), "tables")
    describe.describe_experiments({}, {"cub_n1": "one meanshape"})
    assert _snapshot(work) == before
