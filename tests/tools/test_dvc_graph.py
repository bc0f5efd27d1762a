"""Self-tests of tools/dvc_graph.py on synthetic trees and toy params."""

import textwrap
from pathlib import Path

from tools.dvc_graph import (
    Stage,
    compare_params,
    deps_problems,
    expand_stages,
    import_chain,
    import_closure,
)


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
