"""The settings registry: which settings exist, where each is shown, logged and trained.

A setting is one entry of ``params.yaml``'s ``settings:`` (a
:class:`~pipeline.config.Setting`, one or several rows of the paper's tables). Every
other module asks this one about a setting:

- the paper tables that show it (:data:`PAPER_TABLES`, :func:`tables_of`) and the
  MLflow experiment its runs are logged to (:func:`experiment_of`: that of the first
  table showing it). ``pipeline/tables/specs.py`` holds the rows with the paper's
  numbers and a test keeps both in step; the membership lives here, not derived from
  the specs, so that train and evaluate (which name the experiment) do not depend on
  the presentation code;
- the mask set it trains and is evaluated on (:func:`mask_set`:
  ``<dataset>-<masks>``, the name of its ``data/masks/`` and ``data/preprocessed/``
  folders; :func:`split_mask_set` is the inverse);
- its twin (:func:`pretrained_twin`): a ``pretrained: false`` setting equal to a
  pretrained one in the whole record except that flag and the description. The twin
  is declared in the setting (``twin: <name>``) and checked when params are loaded
  (:func:`pipeline.config.twin_differences`; an undeclared twin is an error too), so
  that a train stage depends on its own setting's keys only. Without
  ImageNet weights both would train from scratch, so the unpretrained one is an alias
  (:func:`alias_of`): its train stage records ``alias.json`` (:func:`write_alias`)
  instead of repeating the run, and later stages read it (:func:`read_alias`);
- whether its encoder starts from ImageNet weights (:func:`uses_imagenet`);
- its seeds (:func:`seed_base`, :func:`seed_runs`, :func:`is_replica`): a replica
  (a :class:`~pipeline.config.Replica` under ``seeds:``, ``replica_of: <setting>``,
  ``seed: k``) trains that setting with ``train.seed + k`` in the second pipeline,
  ``seeds/dvc.yaml``; its runs are logged to
  the setting's experiment, tagged with the setting as their seed group, and
  ``seeds/`` decides the claims over them (mean, standard deviation, n), while the
  paper's tables, figures and report page show each setting's own run (index 0).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.atomic import write_json
from pipeline.config import DATASETS, MASK_SOURCES, Params, Setting

ALIAS_FILE = "alias.json"
OTHER_EXPERIMENT = "other"  # runs of a setting that no table shows
# The run whose network the performance table measures (the `perf` stage, dvc.yaml).
PERF_SETTING = "auto4_n4"


@dataclass(frozen=True)
class PaperTable:
    """A table of the paper as the registry sees it.

    Attributes:
        name: the table's name (``TableSpec.name`` and the file names under
            ``reports/tables/``).
        experiment: the MLflow experiment of the settings it is the first to show.
        settings: the settings its rows show, in row order.
    """

    name: str
    experiment: str
    settings: tuple[str, ...]


PAPER_TABLES: tuple[PaperTable, ...] = (
    PaperTable(
        "table2_p3d_iou3d", "table2", ("aeroplane_n8", "car_n10", "aerocar_n2_maskrcnn")
    ),
    PaperTable("table3_cub", "table3", ("cub_n1", "cub_n14")),
    PaperTable(
        "table4_meanshapes",
        "table4",
        ("aerocar_n1", "aerocar_n2", "auto4_n1", "auto4_n4", "all12_n1", "all12_n12"),
    ),
    PaperTable(
        "table5_subdivision", "table5", ("auto4_n4_l3", "auto4_n4_l4", "auto4_n4")
    ),
    PaperTable(
        "supp_masks",
        "supp_masks",
        ("aerocar_n2_maskrcnn", "aerocar_n2", "auto4_n4_maskrcnn", "auto4_n4"),
    ),
    PaperTable(
        "supp_pretrain_p3d",
        "supp_pretrain",
        ("aerocar_n2", "aerocar_n2_scratch", "auto4_n4", "auto4_n4_scratch"),
    ),
    PaperTable("supp_pretrain_cub", "supp_pretrain", ("cub_n14", "cub_n14_scratch")),
    PaperTable(
        "supp_cub_meanshapes", "supp_cub", ("cub_n1", "cub_n10", "cub_n14", "cub_n18")
    ),
    PaperTable(
        "supp_classification",
        "supp_classification",
        ("aerocar_n2", "auto4_n4", "all12_n12"),
    ),
)


def setting_experiment() -> dict[str, str]:
    """MLflow experiment of every setting a table shows: the first table's."""
    out: dict[str, str] = {}
    for t in PAPER_TABLES:
        for s in t.settings:
            out.setdefault(s, t.experiment)
    return out


def experiment_of(name: str) -> str:
    """MLflow experiment of setting ``name`` (:data:`OTHER_EXPERIMENT` if untabled)."""
    return setting_experiment().get(name, OTHER_EXPERIMENT)


def tables_of(name: str) -> tuple[str, ...]:
    """Names of the paper tables that show setting ``name``, in table order."""
    return tuple(t.name for t in PAPER_TABLES if name in t.settings)


def mask_set(setting: Setting) -> str:
    """``<dataset>-<masks>``: the mask set (and preprocessed folder) a setting uses."""
    return f"{setting.dataset}-{setting.masks}"


def split_mask_set(key: str) -> tuple[str, str]:
    """``"p3d-pointrend"`` -> ``("p3d", "pointrend")``, the inverse of :func:`mask_set`.

    Raises:
        ValueError: an unknown dataset or mask source, naming the known ones.
    """
    dataset, _, masks = key.partition("-")
    if dataset not in DATASETS:
        raise ValueError(
            f"mask set {key!r}: unknown dataset {dataset!r} (known: {DATASETS})"
        )
    if masks not in MASK_SOURCES:
        raise ValueError(
            f"mask set {key!r}: unknown mask source {masks!r} (known: {MASK_SOURCES})"
        )
    return dataset, masks


def pretrained_twin(name: str, params: Params) -> str | None:
    """The pretrained setting that ``name`` (``pretrained: false``) differs from only
    in the flag and the description, or None (also for a pretrained ``name``).

    Its ``twin`` key, checked at load; independent of whether ImageNet weights are
    given (see :func:`alias_of`). A seed replica's twin is the twin's replica of the
    same seed index, or None when there is none.
    """
    twin = params.setting(name).twin
    if twin is None or not is_replica(name, params):
        return twin
    return seed_runs(twin, params).get(params.seed_index(name))


def alias_of(name: str, params: Params) -> str | None:
    """The setting whose run ``name`` repeats exactly, or None if it trains its own.

    Without ImageNet weights (``model.imagenet_weights: null``) a pretrained setting
    trains from scratch, so its ``pretrained: false`` twin would repeat that run.
    """
    if params.model.imagenet_weights is not None:
        return None
    return pretrained_twin(name, params)


def seed_base(name: str, params: Params) -> str:
    """The setting that ``name`` is a seed replica of, or ``name`` itself."""
    replica = params.replica(name)
    return name if replica is None else replica.replica_of


def is_replica(name: str, params: Params) -> bool:
    """Whether ``name`` is a seed replica (``seeds:``), not a setting (``settings:``)."""
    return params.replica(name) is not None


def seed_runs(base: str, params: Params) -> dict[int, str]:
    """``{seed index: name}`` of setting ``base`` and its seed replicas, by index."""
    runs = {0: base} if base in params.settings else {}
    for name, r in params.seeds.items():
        if r.replica_of == base:
            runs[r.seed] = name
    return dict(sorted(runs.items()))


def base_settings(params: Params) -> list[str]:
    """The settings (not their seed replicas), in ``params.yaml`` order."""
    return list(params.settings)


def uses_imagenet(setting: Setting, params: Params) -> bool:
    """Whether the setting's encoder starts from ImageNet weights (else from scratch)."""
    return setting.pretrained and params.model.imagenet_weights is not None


def write_alias(model_dir: Path, twin: str) -> None:
    """Record in a setting's model folder that it is an alias of ``twin``."""
    reason = f"no ImageNet weights: {twin} already trained from scratch with the same setting"
    write_json(Path(model_dir) / ALIAS_FILE, {"alias_of": twin, "reason": reason})


def read_alias(model_dir: Path) -> dict[str, Any] | None:
    """The alias record of a setting's model folder (``alias_of``, ``reason``), or None."""
    path = Path(model_dir) / ALIAS_FILE
    return json.loads(path.read_text()) if path.exists() else None
