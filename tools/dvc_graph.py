"""The DVC stage graph read as text: stages expanded, scripts' imports, params lists.

Usage: ``from tools.dvc_graph import expand_stages, deps_problems, compare_params``
(a library for the tests; it has no command line).

Text only (ast + yaml, nothing of the project is imported), so it takes a second and
keeps working when modules move. :func:`expand_stages` expands every stage of the
pipeline files (``foreach`` over lists, mappings and ``${...}`` variables from
``vars:`` and params.yaml, as DVC does); :func:`import_closure` finds every repository
module a stage script imports, transitively (function-level imports, ``from pkg
import submodule`` and non-empty package ``__init__.py`` files included; ``if
TYPE_CHECKING:`` blocks not), stopping at MLflow-only code (:data:`MLFLOW_ONLY`);
:func:`deps_problems` judges a stage's ``deps:`` against that closure (a code dep,
anything outside data/, models/, reports/, seeds/, under which no module of the
closure lies is stale); :func:`compare_params` judges a stage group's ``params:``
against the keys its stages read (recorded by pipeline/config.py).

tests/test_dvc_graph.py checks this repository's dvc.yaml files with it;
tests/stages/test_repro_tiny.py checks the ``params:`` lists after a tiny run.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Mapping
from functools import cache
from pathlib import Path
from typing import Any, NamedTuple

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
    """``ctx[a][b]`` for ``a.b``; KeyError naming the variable when it is not set."""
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
    """The params.yaml keys of a ``params:`` list (other files' entries dropped)."""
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
    """The dep is data or a model (under :data:`DATA_ROOTS`), not code."""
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
    """``key`` is ``section`` or a key below it (``train.lr`` is under ``train``)."""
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
    """The stages by group (``train`` -> ``train@a``, ``train@b``), in order."""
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
