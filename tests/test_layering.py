"""The import layers of STYLE.md, checked on the source (AST), not at run time."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PIPELINE = ROOT / "pipeline"

# pipeline module or sub-package -> the pipeline layers it may import (itself included).
# Every module of pipeline/ must be listed: a new one is placed here on purpose.
_CORE = {"geometry", "render", "metrics", "losses", "model"}
ALLOWED = {
    # plumbing with no project imports
    "config": set(),
    "atomic": set(),
    "scalars": set(),
    "meshio": set(),
    "determinism": set(),
    "distributed": set(),
    # the library layers
    "geometry": {"geometry"},
    "render": {"geometry", "render"},
    "metrics": {"geometry", "render", "metrics"},
    "losses": {"geometry", "render", "metrics", "losses"},
    "model": {"config"} | _CORE,
    "data": {"atomic", "config", "geometry", "render", "data"},
    "settings": {"atomic", "config", "settings"},
    "checkpoint": {"atomic", "config", "checkpoint"} | _CORE,
    # the application modules on top
    "train_artifacts": {"atomic", "meshio", "train_artifacts"} | _CORE,
    "train": {"atomic", "checkpoint", "config", "data", "scalars", "train"}
    | {"determinism", "distributed", "train_artifacts"}
    | _CORE,
    "evaluate": {"config", "data", "evaluate"} | _CORE,
    "perf": {"perf"} | _CORE,
    "tables": {"config", "scalars", "settings", "tables"},
    "reports": {"atomic", "config", "reports", "settings", "tables"},
    "reconstruct": {"atomic", "checkpoint", "data", "meshio", "reconstruct"} | _CORE,
    "figures": {"atomic", "data", "figures", "meshio", "geometry", "render"},
    "__main__": {"atomic", "checkpoint", "config", "data", "reconstruct"} | _CORE,
    "__init__": set(),
}
# Third-party imports allowed in the lowest layers (stdlib is always allowed).
THIRD_PARTY = {
    "geometry": {"torch"},
    "render": {"torch"},
    "atomic": {"numpy"},  # write_npz: arrays with the same bytes every run
    "config": {"yaml"},
    "meshio": {"numpy", "torch"},
    "determinism": {"torch"},
    "distributed": {"torch"},
}
FORBIDDEN_EVERYWHERE = {"mlflow", "dvc"}


def _layer(path: Path) -> str:
    rel = path.relative_to(PIPELINE)
    return rel.parts[0].removesuffix(".py")


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.append(node.module)
    return names


def check_file(path: Path, layer: str, names: list[str]) -> list[str]:
    """Return the violations of one module (used by the test and its self-test)."""
    import sys

    errors = []
    for name in names:
        top = name.split(".")[0]
        if top in FORBIDDEN_EVERYWHERE:
            errors.append(f"{path}: imports {name} (no mlflow/dvc in pipeline/)")
        if top == "argparse" and path.name != "__main__.py":
            errors.append(f"{path}: argparse outside pipeline/__main__.py")
        if top == "pipeline":
            parts = name.split(".")
            target = parts[1] if len(parts) > 1 else ""
            if layer in ALLOWED and target not in ALLOWED[layer]:
                errors.append(f"{path}: layer {layer!r} imports pipeline.{target}")
        elif layer in THIRD_PARTY and top not in sys.stdlib_module_names:
            if top not in THIRD_PARTY[layer] and top != "__future__":
                errors.append(f"{path}: layer {layer!r} imports third-party {top!r}")
    return errors


def test_pipeline_respects_layers():
    errors = []
    for path in sorted(PIPELINE.rglob("*.py")):
        layer = _layer(path)
        if layer not in ALLOWED:
            errors.append(f"{path}: module {layer!r} has no place in ALLOWED")
            continue
        errors += check_file(path, layer, _imports(path))
    assert not errors, "\n".join(errors)


@pytest.mark.parametrize(
    "layer, name",
    [
        ("geometry", "pipeline.render"),
        ("data", "pipeline.model"),
        ("render", "numpy"),
        ("metrics", "mlflow"),
        ("config", "pipeline.geometry"),
    ],
)
def test_checker_catches_violations(layer, name):
    assert check_file(PIPELINE / f"{layer}" / "x.py", layer, [name])


def test_checker_accepts_allowed():
    assert not check_file(
        PIPELINE / "model" / "x.py", "model", ["pipeline.render", "torch"]
    )
