"""dvc.yaml against the code: each stage's ``deps:`` cover exactly what it imports.

Text only (ast + yaml, nothing of the project is imported), so it takes a second and
keeps working when modules move. For every stage of dvc.yaml (``foreach`` expanded
over lists, mappings and ``${...}`` variables from ``vars:`` and params.yaml), the
script its ``cmd`` runs and every repository module that script imports, transitively
(function-level imports, ``from pkg import submodule`` and non-empty package
``__init__.py`` files included; ``if TYPE_CHECKING:`` blocks not), must lie under one
of the stage's deps. A code dep (anything outside data/, models/, reports/) under
which no module of the closure lies is stale. The closure stops at MLflow-only code
(:data:`MLFLOW_ONLY`), which no stage lists.

The stage expansion and :func:`compare_params` are shared with
tests/stages/test_repro_tiny.py, which checks the ``params:`` lists against the keys
each stage reads (recorded by pipeline/config.py).
"""

from __future__ import annotations

import ast
import re
import textwrap
from collections.abc import Iterable, Mapping
from functools import cache
from pathlib import Path
from typing import Any, NamedTuple

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DATA_ROOTS = ("data", "models", "reports", "seeds")  # deps there are data, not code
# The pipeline files: the default one and the seed replicas' (paths from the repo root,
# wdir: ..). A stage of the second is named as DVC names it, "seeds/dvc.yaml:train@x".
PIPELINES = ("dvc.yaml", "seeds/dvc.yaml")
# MLflow-only code: it feeds MLflow and writes nothing DVC tracks (checked by
# tests/stages/tracking/test_package.py), so no stage output depends on it and no stage
# lists it in deps: a change to how runs are described or tagged reruns nothing. The
# one value of it that reaches an output is the run id the train stage writes into
# models/<s>/mlflow_run.json.
MLFLOW_ONLY = ("stages/tracking",)
# load_params reads these for every stage (the profile and its overrides).
ALWAYS_READ: tuple[str, ...] = ()  # no key is read by every stage


class Stage(NamedTuple):
    """One expanded stage of dvc.yaml."""

    name: str  # "train@cub_n1"
    group: str  # "train"
    cmd: str
    deps: list[str]
    params: list[str]  # params.yaml keys, interpolated, in the template's order
    local: dict[str, Any]  # {"key": ..., "item": ...} of a foreach stage, else {}


# --- dvc.yaml ------------------------------------------------------------------

_VAR = re.compile(r"\$\{\s*([\w.\-]+)\s*\}")


def _lookup(ctx: Mapping[str, Any], dotted: str) -> Any:
    node: Any = ctx
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise KeyError(f"dvc.yaml: ${{{dotted}}} is not defined")
        node = node[part]
    return node


def interpolate(value: Any, ctx: Mapping[str, Any]) -> Any:
    """DVC's ``${a.b}`` substitution in a string, list or mapping (a copy).

    A string that is a single ``${...}`` becomes the value itself (a list or mapping
    for ``foreach``); otherwise each ``${...}`` is replaced by its text.
    """
    if isinstance(value, str):
        whole = _VAR.fullmatch(value.strip())
        if whole:
            return _lookup(ctx, whole.group(1))
        return _VAR.sub(lambda m: str(_lookup(ctx, m.group(1))), value)
    if isinstance(value, list):
        return [interpolate(v, ctx) for v in value]
    if isinstance(value, dict):
        return {interpolate(k, ctx): interpolate(v, ctx) for k, v in value.items()}
    return value


def _entry(item: Any) -> str:
    """A deps/params entry's path or key (``{path: {...}}`` entries carry options)."""
    return next(iter(item)) if isinstance(item, dict) else str(item)


def _params_keys(entries: Iterable[Any]) -> list[str]:
    keys = []
    for e in entries:
        if isinstance(e, dict):  # {params.yaml: [keys]} or {other.yaml: [...]}
            for file, ks in e.items():
                if file == "params.yaml":
                    keys += list(ks or [])
        else:
            keys.append(str(e))
    return keys


def load_vars(root: Path = ROOT, pipeline: str = "dvc.yaml") -> dict[str, Any]:
    """The interpolation context: params.yaml beside the pipeline file (DVC's default),
    then its ``vars:`` (paths relative to the pipeline file)."""
    ctx: dict[str, Any] = {}
    here = (root / pipeline).parent
    if (here / "params.yaml").exists():
        ctx.update(yaml.safe_load((here / "params.yaml").read_text()) or {})
    dvc = yaml.safe_load((root / pipeline).read_text())
    for v in dvc.get("vars", []) or []:
        if isinstance(v, dict):
            ctx.update(v)
        else:  # a file, optionally "file:key1,key2"
            file, _, keys = str(v).partition(":")
            data = yaml.safe_load((here / file).read_text()) or {}
            ctx.update({k: data[k] for k in keys.split(",")} if keys else data)
    return ctx


def expand_stages(root: Path = ROOT, pipeline: str | None = None) -> list[Stage]:
    """Every stage of a pipeline file (default: each of :data:`PIPELINES` that
    exists), ``foreach`` expanded as DVC does (``name@key``; ``file:name@key`` for a
    file other than the root dvc.yaml)."""
    if pipeline is None:
        found = [p for p in PIPELINES if (root / p).exists()]
        return [s for p in found for s in expand_stages(root, p)]
    dvc = yaml.safe_load((root / pipeline).read_text())
    ctx = load_vars(root, pipeline)
    prefix = "" if pipeline == "dvc.yaml" else f"{pipeline}:"
    out = []
    for name, spec in dvc["stages"].items():
        group = prefix + name
        if "matrix" in spec:
            raise NotImplementedError(f"dvc.yaml: {group}: matrix stages")
        if "foreach" not in spec:
            items: list[tuple[str | None, dict]] = [(None, {})]
        else:
            each = interpolate(spec["foreach"], ctx)
            if isinstance(each, dict):
                pairs = list(each.items())
            else:
                pairs = [(str(v), v) for v in each]
            items = [(k, {"item": v, "key": k}) for k, v in pairs]
        body = spec.get("do", spec)
        for key, local in items:
            full = {**ctx, **local}
            out.append(
                Stage(
                    name=group if key is None else f"{group}@{key}",
                    group=group,
                    cmd=interpolate(body["cmd"], full),
                    deps=[_entry(d) for d in interpolate(body.get("deps", []), full)],
                    params=_params_keys(interpolate(body.get("params", []), full)),
                    local=local,
                )
            )
    return out


def script_of(cmd: str, root: Path = ROOT) -> Path:
    """The repository file a ``python -m mod`` or ``python file.py`` command runs."""
    m = re.search(r"\bpython3?\s+(?:-m\s+(\S+)|(\S+\.py))", cmd)
    if not m:
        raise ValueError(f"no python script in cmd {cmd!r}")
    path = module_file(m.group(1), root) if m.group(1) else root / m.group(2)
    if path is None or not path.is_file():
        raise FileNotFoundError(f"cmd {cmd!r}: script not found")
    return path


# --- the import closure ----------------------------------------------------------


def module_file(name: str, root: Path = ROOT) -> Path | None:
    """``a.b`` -> root/a/b.py or root/a/b/__init__.py, None when not in the repo."""
    base = root.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _is_empty(path: Path) -> bool:
    """No statement but a docstring: importing the file runs nothing."""
    body = ast.parse(path.read_text()).body
    if (
        body
        and isinstance(body[0], ast.Expr)
        and isinstance(body[0].value, ast.Constant)
    ):
        body = body[1:]
    return not body


def _type_checking_only(tree: ast.AST) -> set[int]:
    """ids of the nodes under ``if TYPE_CHECKING:`` (never imported at run time)."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = getattr(test, "id", None) or getattr(test, "attr", None)
            if name == "TYPE_CHECKING":
                for child in node.body:
                    skip |= {id(n) for n in ast.walk(child)}
    return skip


def imported_modules(path: Path, root: Path = ROOT) -> list[tuple[str, bool]]:
    """(dotted name, must exist) of what ``path`` imports, each package level included.

    ``from pkg import name`` gives ``pkg`` (must exist) and ``pkg.name`` (a submodule
    or not: a function or class of ``pkg``).
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    skip = _type_checking_only(tree)
    rel = list(path.relative_to(root).with_suffix("").parts)
    package = rel[:-1]  # a module's package; for __init__.py the package itself
    names: list[tuple[str, bool]] = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            bases = [a.name for a in node.names]
            subs: list[str] = []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                up = (
                    package[: len(package) - (node.level - 1)]
                    if node.level > 1
                    else package
                )
                base = ".".join(up + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            bases = [base]
            subs = [f"{base}.{a.name}" for a in node.names if a.name != "*"]
        else:
            continue
        for name in bases:
            parts = name.split(".")
            names += [(".".join(parts[: i + 1]), True) for i in range(len(parts))]
        names += [(sub, False) for sub in subs]
    return names


class Closure(NamedTuple):
    """The repository files a script runs and, for each, the file that imported it."""

    files: set[str]  # repository-relative posix paths
    parent: dict[str, str]
    unresolved: list[str]  # "file: imports pkg.mod" for local imports with no file


def local_packages(root: Path = ROOT) -> set[str]:
    """Top-level names importable from the repository root (packages and modules)."""
    names = {p.name for p in root.iterdir() if (p / "__init__.py").is_file()}
    return names | {p.stem for p in root.glob("*.py")}


@cache
def import_closure(
    script: str, root: Path = ROOT, stop: tuple[str, ...] = MLFLOW_ONLY
) -> Closure:
    """Transitive closure of repository modules imported by ``script`` (a repo path),
    without the files under ``stop`` and what only they import."""
    local = local_packages(root)
    files: set[str] = set()
    parent: dict[str, str] = {}
    unresolved: list[str] = []
    todo = [root / script]
    while todo:
        path = todo.pop()
        rel = path.relative_to(root).as_posix()
        if rel in files:
            continue
        files.add(rel)
        for name, required in imported_modules(path, root):
            if name.split(".")[0] not in local:
                continue
            target = module_file(name, root)
            if target is None:
                if required:
                    unresolved.append(f"{rel}: imports {name}")
                continue
            trel = target.relative_to(root).as_posix()
            if covered(trel, stop):
                continue
            if trel not in files and trel not in parent:
                parent[trel] = rel
            todo.append(target)
    # an empty __init__.py runs nothing: editing its docstring changes no output
    files = {
        f for f in files if not (f.endswith("__init__.py") and _is_empty(root / f))
    }
    return Closure(files, parent, sorted(set(unresolved)))


def import_chain(closure: Closure, file: str) -> str:
    """``stages/x.py -> pipeline/a.py -> file``: how the script reaches ``file``."""
    chain = [file]
    while chain[-1] in closure.parent:
        chain.append(closure.parent[chain[-1]])
    return " -> ".join(reversed(chain))


def covered(path: str, deps: Iterable[str]) -> bool:
    """``path`` is a deps entry or lies in a folder that is one."""
    return any(
        path == d.rstrip("/") or path.startswith(d.rstrip("/") + "/") for d in deps
    )


def is_data(dep: str) -> bool:
    return dep.split("/")[0] in DATA_ROOTS


def deps_problems(stage: Stage, root: Path = ROOT) -> list[str]:
    """Files the stage runs that no dep covers, stale code deps, broken imports."""
    script = script_of(stage.cmd, root).relative_to(root).as_posix()
    closure = import_closure(script, root)
    problems = [f"{stage.name}: unresolved import {u}" for u in closure.unresolved]
    for f in sorted(closure.files):
        if not covered(f, stage.deps):
            problems.append(
                f"{stage.name}: {f} is not in deps ({import_chain(closure, f)})"
            )
    for d in stage.deps:
        if is_data(d):
            continue
        if covered(d, MLFLOW_ONLY):
            problems.append(f"{stage.name}: dep {d} is MLflow-only (MLFLOW_ONLY)")
            continue
        if not any(covered(f, [d]) for f in closure.files):
            what = (
                "no such path"
                if not (root / d).exists()
                else "nothing imported is in it"
            )
            problems.append(f"{stage.name}: stale dep {d} ({what})")
        if d.rstrip("/") in local_packages(root):
            problems.append(
                f"{stage.name}: dep {d} is a whole package; name its layers"
            )
    return problems


# --- params: declared (dvc.yaml) against read (recorded at run time) -------------


def leaf_keys(raw: Mapping[str, Any], prefix: str = "") -> set[str]:
    """Dotted leaf keys of a params mapping."""
    out: set[str] = set()
    for k, v in raw.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out |= leaf_keys(v, key + ".")
        else:
            out.add(key)
    return out


def _under(key: str, section: str) -> bool:
    return key == section or key.startswith(section + ".")


class ParamsMismatch(NamedTuple):
    """How the ``params:`` list of one dvc.yaml stage group differs from its reads."""

    undeclared: dict[str, list[str]]  # stage -> keys it reads that no entry covers
    unread: list[str]  # template entries that no stage of the group reads at all
    over_declared: dict[str, list[str]]  # template entry -> its keys no stage reads

    def __bool__(self) -> bool:
        return bool(self.undeclared or self.unread or self.over_declared)


def compare_params(
    template: list[str],
    runs: Mapping[str, tuple[list[str], Iterable[str]]],
    keys: Iterable[str],
    always_read: Iterable[str] = ALWAYS_READ,
) -> ParamsMismatch:
    """Compare one stage group's declared params with the keys its stages read.

    A declared entry covers itself and every key below it (``train`` covers
    ``train.lr``). A read of a mapping itself (``settings``: the stage iterated the
    table) counts as reading every key below it. Over- and under-use are judged
    over the whole ``foreach`` group, since one template declares for all of them:
    an entry is unread when no stage reads anything under it, and over-declared
    when it is a section some of whose keys no stage reads (declare those leaves).

    Args:
        template: the group's ``params:`` entries as written (``settings.${key}``).
        runs: stage name -> (its entries interpolated, in template order; the keys
            it read).
        keys: every leaf key of the params file (see :func:`leaf_keys`).
        always_read: keys every stage reads (none in this project).

    Returns:
        A :class:`ParamsMismatch`, false when the list is exact.
    """
    keys = set(keys)
    undeclared: dict[str, list[str]] = {}
    ever_read = [False] * len(template)
    never_read: list[set[str] | None] = [None] * len(template)
    for stage, (declared, read) in runs.items():
        if len(declared) != len(template):
            raise ValueError(
                f"{stage}: {len(declared)} entries, template {len(template)}"
            )
        read = set(read) | set(always_read)
        missing = sorted(r for r in read if not any(_under(r, d) for d in declared))
        if missing:
            undeclared[stage] = missing
        for i, d in enumerate(declared):
            if any(_under(r, d) or _under(d, r) for r in read):
                ever_read[i] = True
            below = {k for k in keys if _under(k, d)}
            unread = {k[len(d) :] for k in below if not any(_under(k, r) for r in read)}
            never_read[i] = unread if never_read[i] is None else never_read[i] & unread
    unread_entries = [t for t, r in zip(template, ever_read) if not r]
    over = {
        t: sorted(t + suffix for suffix in nr)
        for t, r, nr in zip(template, ever_read, never_read)
        if r and nr and "" not in nr
    }
    return ParamsMismatch(undeclared, unread_entries, over)


def group_runs(stages: Iterable[Stage]) -> dict[str, list[Stage]]:
    out: dict[str, list[Stage]] = {}
    for s in stages:
        out.setdefault(s.group, []).append(s)
    return out


def template_params(group: str, root: Path = ROOT) -> list[str]:
    """A group's ``params:`` entries as written in its pipeline file (not
    interpolated); ``group`` is ``train`` or ``seeds/dvc.yaml:train``."""
    pipeline, _, name = group.rpartition(":")
    dvc = yaml.safe_load((root / (pipeline or "dvc.yaml")).read_text())
    spec = dvc["stages"][name]
    return _params_keys(spec.get("do", spec).get("params", []))


# --- the tests -------------------------------------------------------------------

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
    for group in ("synth", "import", "preprocess"):
        for s in _stages(group):
            assert covered(camera, s.deps), f"{s.name}: {camera} is not in its deps"


def test_the_tables_are_a_dep_of_the_tables_stage_only_among_the_fan_ins():
    tables = _existing("pipeline/tables/fill.py")
    assert covered(tables, _stages("tables")[0].deps)
    for group in ("synth", "import", "import_masks", "preprocess"):
        assert not any(covered(tables, s.deps) for s in _stages(group)), group


# --- self-tests of the helpers, on synthetic inputs ------------------------------


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    return tmp_path


def test_closure_follows_every_kind_of_import(tmp_path):
    root = _tree(
        tmp_path,
        {
            "pkg/__init__.py": '"""Docstring only."""\n',
            "pkg/a/__init__.py": "from pkg.a.b import f\n",
            "pkg/a/b.py": "def f():\n    from pkg import late\n",
            "pkg/late.py": "from . import rel\nfrom .sub import deep\n",
            "pkg/rel.py": "",
            "pkg/sub/__init__.py": "",
            "pkg/sub/deep.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
            "    import pkg.typing_only\n",
            "pkg/typing_only.py": "",
            "pkg/unused.py": "",
            "st/__init__.py": "",
            "st/run.py": "import os\nfrom pkg.a import b\nimport pkg.missing\n",
        },
    )
    c = import_closure("st/run.py", root)
    assert c.files == {
        "st/run.py",
        "pkg/a/__init__.py",
        "pkg/a/b.py",
        "pkg/late.py",
        "pkg/rel.py",
        "pkg/sub/deep.py",
    }
    assert c.unresolved == ["st/run.py: imports pkg.missing"]
    assert import_chain(c, "pkg/rel.py").endswith(
        "pkg/a/b.py -> pkg/late.py -> pkg/rel.py"
    )
    assert import_chain(c, "pkg/rel.py").startswith("st/run.py -> ")


def test_deps_problems_name_misses_and_stale_deps(tmp_path):
    root = _tree(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/geo/__init__.py": "",
            "pkg/geo/cam.py": "",
            "pkg/tab.py": "",
            "st/__init__.py": "",
            "st/run.py": "from pkg.geo import cam\n",
        },
    )
    ok = Stage(
        "run", "run", "python -m st.run x", ["st/run.py", "pkg/geo", "data/x"], [], {}
    )
    assert deps_problems(ok, root) == []
    miss = ok._replace(deps=["st/run.py", "pkg/tab.py", "pkg/gone.py"])
    got = deps_problems(miss, root)
    assert got == [
        "run: pkg/geo/cam.py is not in deps (st/run.py -> pkg/geo/cam.py)",
        "run: stale dep pkg/tab.py (nothing imported is in it)",
        "run: stale dep pkg/gone.py (no such path)",
    ]


def test_the_closure_stops_at_mlflow_only_code(tmp_path):
    root = _tree(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "",
            "pkg/for_tracking.py": "",
            "stages/__init__.py": "",
            "stages/run.py": "from stages.tracking import runs\nfrom pkg import a\n",
            "stages/tracking/__init__.py": "",
            "stages/tracking/runs.py": "from pkg import for_tracking\n",
        },
    )
    assert import_closure("stages/run.py", root).files == {"stages/run.py", "pkg/a.py"}
    deps = ["stages/run.py", "pkg/a.py"]
    stage = Stage("run", "run", "python -m stages.run", deps, [], {})
    assert deps_problems(stage, root) == []
    listed = stage._replace(deps=[*deps, "stages/tracking"])
    assert deps_problems(listed, root) == [
        "run: dep stages/tracking is MLflow-only (MLFLOW_ONLY)"
    ]


def test_foreach_expansion_over_lists_mappings_and_params(tmp_path):
    root = _tree(
        tmp_path,
        {
            "params.yaml": "rows: {r1: {ds: a}, r2: {ds: b}}\n",
            "dvc.yaml": textwrap.dedent(
                """\
                vars:
                  - sets: {a-x: {ds: a}}
                stages:
                  s1:
                    foreach: [a, b]
                    do: {cmd: "python -m m ${item}", deps: ["d/${item}"]}
                  s2:
                    foreach: ${sets}
                    do:
                      cmd: python -m m ${key}
                      deps: ["d/${item.ds}"]
                      params: ["rows.${key}"]
                  s3:
                    foreach: ${rows}
                    do:
                      cmd: python -m m ${key}
                      params: ["rows.${key}.ds", {params.yaml: [top]}]
                  s4: {cmd: python -m m, deps: [{d/x: {}}]}
                """
            ),
        },
    )
    stages = expand_stages(root)
    got = {s.name: (s.cmd, s.deps, s.params) for s in stages}
    assert got == {
        "s1@a": ("python -m m a", ["d/a"], []),
        "s1@b": ("python -m m b", ["d/b"], []),
        "s2@a-x": ("python -m m a-x", ["d/a"], ["rows.a-x"]),
        "s3@r1": ("python -m m r1", [], ["rows.r1.ds", "top"]),
        "s3@r2": ("python -m m r2", [], ["rows.r2.ds", "top"]),
        "s4": ("python -m m", ["d/x"], []),
    }
    assert (
        stages[2].local == {"key": "a-x", "item": {"ds": "a"}}
        and stages[-1].local == {}
    )


KEYS = {
    "profile", "train.lr", "train.epochs", "eval.k",
    "settings.a.x", "settings.a.y", "settings.b.x", "settings.b.y",
}  # fmt: skip


def _runs(template, reads):
    return {
        f"s@{k}": ([t.replace("${key}", k) for t in template], r)
        for k, r in reads.items()
    }


def test_compare_params_exact_list_passes():
    template = ["train", "settings.${key}.x"]
    runs = _runs(template, {"a": ["train.lr", "settings.a.x"], "b": ["train.epochs"]})
    assert not compare_params(template, runs, KEYS)


def test_compare_params_reports_undeclared_and_unread():
    template = ["train.lr", "eval"]
    runs = _runs(template, {"a": ["train.lr", "train.epochs"], "b": ["settings.b.x"]})
    got = compare_params(template, runs, KEYS)
    assert got.undeclared == {"s@a": ["train.epochs"], "s@b": ["settings.b.x"]}
    assert got.unread == ["eval"]
    assert got.over_declared == {}


def test_compare_params_a_section_with_unread_keys_is_over_declared():
    template = ["train", "settings.${key}"]
    runs = _runs(template, {"a": ["train.lr", "settings.a.x"], "b": ["settings.b.x"]})
    got = compare_params(template, runs, KEYS)
    assert got.undeclared == {} and got.unread == []
    assert got.over_declared == {
        "train": ["train.epochs"],
        "settings.${key}": ["settings.${key}.y"],
    }


def test_compare_params_reading_a_table_reads_all_of_it():
    template = ["settings.${key}.x"]
    got = compare_params(template, _runs(template, {"a": ["settings"]}), KEYS)
    assert got.undeclared == {"s@a": ["settings"]}
    template = ["settings"]
    assert not compare_params(template, _runs(template, {"a": ["settings"]}), KEYS)


def test_compare_params_no_key_is_read_by_every_stage():
    # presets are written into params.yaml: no stage reads `profile` unless it says so
    got = compare_params(["train.lr"], _runs(["train.lr"], {"a": ["train.lr"]}), KEYS)
    assert not got
    got = compare_params(["train.lr"], _runs(["train.lr"], {"a": ["profile"]}), KEYS)
    assert got.undeclared == {"s@a": ["profile"]}
