"""Typed, frozen views over ``params.yaml`` (the only settings source).

``load_params(path)`` reads the YAML with ``safe_load`` and builds the
dataclasses below; unknown keys and wrong types raise :class:`ParamsError`
naming the key path, e.g. ``params.yaml: train.epochs: expected int, got str``.
The dataclasses carry types and validation only: every key, ``null`` ones
included, must be present in the file (a missing key is an error naming its path),
so ``params.yaml`` is the one place a value lives: what a stage runs with is what DVC
records.

Profiles are presets *applied to* ``params.yaml``, not read by the stages: the presets
live in ``profiles.yaml`` (:func:`load_presets`), and :func:`apply_preset` writes one
preset's values into their sections of the params text (``python -m pipeline profile
NAME``). The ``cpu`` preset lists every key that any preset sets, so applying a preset
always writes the same keys, and switching presets and back gives the same text.

When :func:`record_reads` is on, reading a field of a loaded params object records
its dotted key (``train.lr``) in a process-wide set, :func:`recorded_reads`; this is
how a test checks each stage's ``params:`` list in ``dvc.yaml``. Serializing
(``to_dict``, ``flat``, ``digest``) and validation read through :func:`untraced`
and do not count.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import re
import threading
import types
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Optional

import yaml

PROFILES = ("tiny", "cpu", "paper")
# The dataset families and mask sources a setting may name (one place; tests check
# dvc.yaml's foreach lists and the per-dataset loss weights against these).
DATASETS = ("p3d", "cub")
MASK_SOURCES = ("pointrend", "maskrcnn", "gt")
# Keys that say how a run is launched, not what it computes: left out of
# Params.digest, so changing them resumes a run's checkpoint instead of discarding it.
LAUNCH_KEYS = ("train.nproc_per_node", "train.dist_timeout_s")


class ParamsError(ValueError):
    """A params file that does not match the schema; the message names the key."""


_reads: set[str] | None = None  # the keys read so far; None = not recording
_pause = threading.local()  # .depth > 0 inside untraced()
_PATH = "_params_path"  # per instance, not a field: the section's dotted key


def record_reads(enabled: bool = True) -> None:
    """Start (from an empty set) or stop recording which params keys are read."""
    global _reads
    _reads = set() if enabled else None


def recorded_reads() -> list[str]:
    """The dotted keys read since :func:`record_reads`, sorted.

    A leaf read gives its key (``settings.cub_n1.classes``); reading a mapping of
    sections itself (iterating ``settings``) gives the mapping's key (``settings``):
    the reader depends on all of it. Reading a section alone records nothing.
    """
    return sorted(_reads or ())


@contextlib.contextmanager
def untraced() -> Iterator[None]:
    """Reads inside the block are not recorded (serializing, logging, validating)."""
    depth = getattr(_pause, "depth", 0)
    _pause.depth = depth + 1
    try:
        yield
    finally:
        _pause.depth = depth


class _Section:
    """Base of the params dataclasses: records field reads while recording is on."""

    def __getattribute__(self, name: str) -> Any:
        value = object.__getattribute__(self, name)
        if (
            _reads is not None
            and name in type(self).__dataclass_fields__
            and not isinstance(value, _Section)
            and not getattr(_pause, "depth", 0)
        ):
            path = object.__getattribute__(self, "__dict__").get(_PATH)
            if path is not None:  # built by load_params, not by hand
                _reads.add(f"{path}.{name}" if path else name)
        return value


@dataclass(frozen=True)
class SynthParams(_Section):
    """The synthetic benchmark (``pipeline/data/synth.py``)."""

    seed: int
    image_height: int  # source scene images, before cropping
    image_width: int
    p3d_per_subtype: int  # instances per Pascal-like CAD sub-type, all splits together
    cub_per_shape_type: int  # bird instances per has_shape type, all splits together
    val_fraction: float
    test_fraction: float
    coarse_mask_resolution: int  # the Mask R-CNN-like mask head resolution
    coarse_boundary_noise: float  # pixels of boundary jitter in coarse masks


@dataclass(frozen=True)
class RealDataParams(_Section):
    """Local roots of the real datasets (all null on the synthetic default)."""

    cub_images: Optional[str]  # .../CUB_200_2011
    cub_annotations: Optional[str]  # .../UCMR_CUB_data/cub
    pascal_root: Optional[str]  # .../PASCAL3D+_release1.1
    pascal_masks: Optional[str]  # folder of segmenter outputs per source
    # Ground-truth masks, taken before the segmenter's (official precedence VOC > SBD > CMR)
    voc_root: Optional[str]  # .../VOC2012 (SegmentationObject, SegmentationClass)
    sbd_root: Optional[str]  # SBD .../dataset (inst/*.mat) or masks_hariharan
    cmr_masks: Optional[str]  # folder of CMR's <class>.mat polygons


@dataclass(frozen=True)
class DataParams(_Section):
    """Which data feed the pipeline and how bad records are handled."""

    source: Literal["synthetic", "real"]
    on_bad_record: Literal["error", "skip"]
    synth: SynthParams
    real: RealDataParams


@dataclass(frozen=True)
class PreprocessParams(_Section):
    """Square crops written once as packed arrays."""

    image_size: int
    pad_factor: float  # MCMR perturb_bbox pf (train/val); test uses 0
    jitter_factor: float  # applied at train time by the loader
    flip_probability: float


@dataclass(frozen=True)
class ModelParams(_Section):
    """Architecture (supplementary architecture table)."""

    nz_feat: int
    texture_size: int  # 0 = the input image size
    deform_hidden: int
    deform_dropout: float
    pose_dropout: float
    imagenet_weights: Optional[str]  # torchvision resnet18 state dict, local file


@dataclass(frozen=True)
class LossWeights(_Section):
    """lambda_1 .. lambda_9 of the supplementary loss-weights table."""

    mask: float
    smooth_shape: float
    smooth_deform: float
    deform: float
    pose: float
    pose_reg: float
    color: float
    style: float
    percept: float


@dataclass(frozen=True)
class LossParams(_Section):
    """Loss weights per dataset plus the perceptual backbone."""

    p3d: LossWeights
    cub: LossWeights
    vgg_weights: Optional[str]  # lpips VGG16 backbone, local file; null = term off
    flip_predictions: bool  # the official symmetry trick


@dataclass(frozen=True)
class TrainParams(_Section):
    """Optimisation schedule; the profile scales epochs and data."""

    epochs: int
    batch_size: int
    lr: float
    lr_after_subdivision: float
    meanshape_lr_scale: float  # LR factor for the meanshapes alone (official: 1)
    subdivide_at: float  # fraction of epochs (paper: 350 / 500)
    seed: int
    # false | true (CPU: bit-exact; CUDA: seeded only) | "strict" (every device
    # bit-exact, or an error naming the op without a deterministic kernel)
    deterministic: Literal[False, True, "strict"]
    num_workers: int
    # intra-op CPU threads of the train, evaluate and perf stages (0 = torch's default,
    # from OMP_NUM_THREADS or the cores); CPU results are bit-exact for one count only
    cpu_threads: int
    log_every_epochs: int
    artifacts_every_epochs: int
    amp_bf16: bool
    max_steps_per_epoch: int  # 0 = the whole split
    # Launch (not in the params digest, see LAUNCH_KEYS): processes per node under
    # torchrun (1 = no torchrun), and the process group's collective timeout.
    nproc_per_node: int
    dist_timeout_s: float

    def for_seed(self, k: int) -> TrainParams:
        """These params for seed index ``k`` of a setting: ``seed + k``, the rest equal.

        ``k`` is a setting's ``seed`` (0 for the setting itself, 1, 2, ... for its
        replicas, :func:`replica_differences`); field reads stay recorded as
        ``train.*`` reads.
        """
        if k == 0:
            return self
        out = dataclasses.replace(self, seed=self.seed + k)
        path = object.__getattribute__(self, "__dict__").get(_PATH)
        if path is not None:
            object.__setattr__(out, _PATH, path)
        return out


@dataclass(frozen=True)
class EvalParams(_Section):
    """Evaluation protocol choices."""

    mask_threshold: float
    voxel_resolution: int
    global_alignment: bool
    inception_weights: Optional[str]  # torchvision inception_v3 state dict
    latency_repeats: int
    qualitative_count: int


@dataclass(frozen=True)
class Setting(_Section):
    """One training setting = one row (or several) of the paper's tables."""

    dataset: str  # one of DATASETS
    classes: tuple[str, ...]
    meanshapes: int
    subdivision: tuple[int, ...]  # start and end level; (3, 3) = fixed
    masks: str  # one of MASK_SOURCES
    pretrained: bool
    # ``pretrained: false`` only: the pretrained setting this one repeats but for the
    # flag (see :func:`twin_differences`); checked when params are loaded, so that a
    # train stage decides "alias or not" from its own setting's keys
    twin: Optional[str]
    # Seeds: a replica (``replica_of: <setting>``) repeats that setting with seed index
    # ``seed`` >= 1 (trained with ``train.seed + seed``); the setting itself has 0 and
    # ``replica_of: null``. Checked at load (see :func:`replica_differences`).
    seed: int
    replica_of: Optional[str]


@dataclass(frozen=True)
class Params(_Section):
    """Everything in ``params.yaml``."""

    profile: Literal["tiny", "cpu", "paper"]
    data: DataParams
    preprocess: PreprocessParams
    model: ModelParams
    loss: LossParams
    train: TrainParams
    eval: EvalParams
    settings: dict[str, Setting]
    # seed replicas of settings (``replica_of``, ``seed`` >= 1): seeds/dvc.yaml's runs
    seeds: dict[str, Setting]
    # what each setting and replica is, for people (the report page, MLflow): a
    # section of its own, so that no computing stage depends on the wording
    descriptions: dict[str, str]

    def setting(self, name: str) -> Setting:
        """The named setting or seed replica, or a ``KeyError`` listing the known names.

        Only that setting's fields count as read, not the whole ``settings`` table.
        """
        for table in ("settings", "seeds"):
            entries = object.__getattribute__(self, table)
            if name in entries:
                return entries[name]
        known = sorted(object.__getattribute__(self, "settings"))
        raise KeyError(f"unknown setting {name!r}; known: {known} and their seeds")

    def loss_weights(self, dataset: str) -> LossWeights:
        """Loss weights of a dataset family (one of :data:`DATASETS`)."""
        if dataset not in DATASETS:
            raise KeyError(f"unknown dataset {dataset!r}; known: {list(DATASETS)}")
        return getattr(self.loss, dataset)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (tuples as lists), for checkpoints and MLflow.

        Not recorded as reads: storing or logging params is not using them.
        """
        with untraced():
            return _plain(dataclasses.asdict(self))

    def flat(self) -> dict[str, Any]:
        """Dotted-key view, e.g. ``{"train.lr": 1e-4}``, without the settings table."""
        d = self.to_dict()
        d.pop("settings")
        d.pop("seeds")
        return flatten(d)

    def digest(self, keys: list[str] | None = None) -> str:
        """Short hash of params values (tags runs and checkpoints).

        Args:
            keys: the dotted keys to hash (a stage's inputs, :func:`values_of`);
                default: every key. The :data:`LAUNCH_KEYS` (how many processes,
                how long a collective may wait) are always left out, so a run killed
                on 8 GPUs, or by a timeout, resumes under another launch.

        Returns:
            12 hex digits.
        """
        d = self.to_dict()
        values = flatten(d) if keys is None else values_of(d, keys)
        for key in LAUNCH_KEYS:
            values.pop(key, None)
            section, name = key.split(".")
            if isinstance(values.get(section), dict):
                values[section] = {
                    k: v for k, v in values[section].items() if k != name
                }
        blob = json.dumps(values, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:12]


def values_of(d: dict[str, Any], keys: list[str]) -> dict[str, Any]:
    """``{dotted key: value}`` of a nested params dict, for the given dotted keys.

    A key naming a section gives the whole section (as DVC records it).

    Raises:
        KeyError: a key not in ``d``.
    """
    out = {}
    for key in keys:
        node: Any = d
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                raise KeyError(f"params: {key}: no such key")
            node = node[part]
        out[key] = node
    return out


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """``{"train": {"lr": 1e-4}}`` as ``{"train.lr": 1e-4}`` (the keys DVC records)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, path: str, src: str) -> Any:
    """Check ``value`` against annotation ``tp``; return the typed value."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], path, src)
    if origin is Literal:
        if not any(type(value) is type(a) and value == a for a in args):  # 1 != True
            raise ParamsError(
                f"{src}: {path}: expected one of {list(args)}, got {value!r}"
            )
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ParamsError(
                f"{src}: {path}: expected a mapping, got {type(value).__name__}"
            )
        return _build(tp, value, path, src)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ParamsError(
                f"{src}: {path}: expected a list, got {type(value).__name__}"
            )
        return tuple(
            _convert(v, args[0], f"{path}[{i}]", src) for i, v in enumerate(value)
        )
    if origin is dict:
        if not isinstance(value, dict):
            raise ParamsError(
                f"{src}: {path}: expected a mapping, got {type(value).__name__}"
            )
        return {k: _convert(v, args[1], f"{path}.{k}", src) for k, v in value.items()}
    if tp is Any:
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(
                f"{src}: {path}: expected float, got {type(value).__name__}"
            )
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamsError(
                f"{src}: {path}: expected int, got {type(value).__name__}"
            )
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ParamsError(
                f"{src}: {path}: expected bool, got {type(value).__name__}"
            )
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ParamsError(
                f"{src}: {path}: expected str, got {type(value).__name__}"
            )
        return value
    raise ParamsError(f"{src}: {path}: unsupported type {_type_name(tp)}")


def _build(cls: type, raw: dict, path: str, src: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in raw:
        if key not in names:
            where = f"{path}.{key}" if path else key
            raise ParamsError(f"{src}: {where}: unknown key (allowed: {sorted(names)})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        where = f"{path}.{f.name}" if path else f.name
        if f.name not in raw:  # null values are written out, never left to a default
            raise ParamsError(f"{src}: {where}: missing required key")
        kwargs[f.name] = _convert(raw[f.name], hints[f.name], where, src)
    obj = cls(**kwargs)
    object.__setattr__(obj, _PATH, path)  # the key prefix its field reads record
    return obj


def load_params(path: str | Path = "params.yaml", profile: str | None = None) -> Params:
    """Read and type-check a params file.

    Args:
        path: the YAML file.
        profile: ``None`` (what the stages do): the file as it is. A preset name:
            the file with that preset of ``profiles.yaml`` (beside ``path``) applied
            in memory, as ``python -m pipeline profile NAME`` would write it; for
            benchmarks and tools that ask "what would this profile run".

    Returns:
        The frozen :class:`Params`.

    Raises:
        ParamsError: unknown key, wrong type or missing key, naming its path.
    """
    src = str(path)
    text = _read_text(Path(path))
    if profile is not None:
        presets = load_presets(Path(path).with_name(PRESETS_FILE))
        text = apply_preset(text, presets, profile, src)
    return params_from_dict(_parse(text, src), src=src)


def params_from_dict(raw: dict, src: str = "params") -> Params:
    """Like :func:`load_params`, from an already-parsed mapping."""
    if "profile" not in raw:
        raise ParamsError(f"{src}: profile: missing required key")
    if raw["profile"] not in PROFILES:
        raise ParamsError(
            f"{src}: profile: expected one of {list(PROFILES)}, got {raw['profile']!r}"
        )
    return _check_settings_and_build(raw, src)


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except OSError as e:
        raise ParamsError(f"{path}: cannot read: {e.strerror}") from None


def _parse(text: str, src: str) -> dict:
    try:
        raw = yaml.safe_load(text) or {}
    except yaml.YAMLError as e:
        raise ParamsError(f"{src}: invalid YAML: {e}") from None
    if not isinstance(raw, dict):
        raise ParamsError(f"{src}: top level must be a mapping")
    return raw


# --- presets (profiles.yaml) applied to params.yaml ----------------------------------

PRESETS_FILE = "profiles.yaml"
BASE_PRESET = "cpu"  # lists every key a preset sets: the values other presets leave out


def load_presets(path: str | Path = PRESETS_FILE) -> dict[str, dict[str, Any]]:
    """The presets of ``profiles.yaml``: ``{name: {dotted key: value}}``.

    Raises:
        ParamsError: an unknown preset, a key outside the params sections, or a key
            some preset sets that the ``cpu`` preset does not list.
    """
    src = str(path)
    raw = _parse(_read_text(Path(path)), src)
    for name, values in raw.items():
        if name not in PROFILES:
            raise ParamsError(
                f"{src}: {name}: unknown preset; expected one of {list(PROFILES)}"
            )
        if not isinstance(values, dict):
            raise ParamsError(f"{src}: {name}: expected a mapping of dotted keys")
        for dotted in values:
            if not isinstance(dotted, str) or dotted.split(".")[0] not in _SECTIONS:
                raise ParamsError(f"{src}: {name}.{dotted}: unknown section")
    missing = [n for n in PROFILES if n not in raw]
    if missing:
        raise ParamsError(f"{src}: {missing[0]}: missing preset")
    base = raw[BASE_PRESET]
    for name, values in raw.items():
        for dotted in values:
            if dotted not in base:
                raise ParamsError(
                    f"{src}: {name}.{dotted}: not in the {BASE_PRESET} preset (it "
                    "lists every key a preset sets, with its default value)"
                )
    return raw


def preset_values(presets: dict[str, dict[str, Any]], name: str) -> dict[str, Any]:
    """Every key a preset writes: its own values, the ``cpu`` preset's for the rest."""
    if name not in presets:
        raise ParamsError(f"profile: expected one of {list(presets)}, got {name!r}")
    return {**presets[BASE_PRESET], **presets[name]}


def apply_preset(
    text: str, presets: dict[str, dict[str, Any]], name: str, src: str = "params"
) -> str:
    """``params.yaml`` text with preset ``name`` written into its sections.

    Each key's value is replaced in place on its own line (comments and layout are
    kept), and the top-level ``profile:`` line names the preset. The result is checked:
    it parses to the preset's values and type-checks as params.

    Raises:
        ParamsError: a key not found as a block-style line of the text, or a preset
            whose values do not type-check (naming the preset and the key).
    """
    values = preset_values(presets, name)
    lines = text.splitlines(keepends=True)
    for dotted, value in values.items():
        i = _find_key_line(lines, dotted, src)
        if _line_value(lines[i]) != value:  # a line that already says it stays as it is
            lines[i] = _with_value(lines[i], _scalar(value))
    i = _find_key_line(lines, "profile", src)
    lines[i] = _with_value(lines[i], name)
    out = "".join(lines)
    raw = _parse(out, src)
    for dotted, value in values_of(raw, list(values)).items():
        if value != values[dotted]:  # the written text reads back as the preset
            raise ParamsError(
                f"{src}: {dotted}: {value!r} written for {values[dotted]!r}"
            )
    params_from_dict(raw, src=f"{src} (profile {name})")
    return out


def preset_differences(
    params_text: str, presets: dict[str, dict[str, Any]], name: str
) -> dict[str, tuple[Any, Any]]:
    """``{key: (params value, preset value)}`` where params differ from preset ``name``."""
    raw = _parse(params_text, "params")
    values = preset_values(presets, name)
    have = values_of(raw, list(values))
    return {k: (have[k], v) for k, v in values.items() if have[k] != v}


_KEY_LINE = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_][\w]*):(?P<rest>.*)$")


def _find_key_line(lines: list[str], dotted: str, src: str) -> int:
    """Index of the block-style line holding ``dotted`` (nested by indentation)."""
    parts = dotted.split(".")
    start, end, indent = 0, len(lines), 0
    for depth, part in enumerate(parts):
        found = None
        for i in range(start, end):
            m = _KEY_LINE.match(lines[i].rstrip("\n"))
            if m is None:
                continue
            width = len(m["indent"])
            if (
                width < indent
                and lines[i].strip()
                and not lines[i].lstrip().startswith("#")
            ):
                break
            if width == indent and m["key"] == part:
                found = i
                break
        if found is None:
            raise ParamsError(
                f"{src}: {dotted}: no block-style line for {part!r} to write the preset into"
            )
        if depth < len(parts) - 1:  # the section's block: the lines indented deeper
            start, end = found + 1, _block_end(lines, found + 1, indent)
            indent = _child_indent(lines, start, end, dotted, src)
        else:
            return found
    raise AssertionError("unreachable")


def _block_end(lines: list[str], start: int, indent: int) -> int:
    for i in range(start, len(lines)):
        stripped = lines[i].strip()
        if stripped and not stripped.startswith("#"):
            if len(lines[i]) - len(lines[i].lstrip(" ")) <= indent:
                return i
    return len(lines)


def _child_indent(lines: list[str], start: int, end: int, dotted: str, src: str) -> int:
    for i in range(start, end):
        stripped = lines[i].strip()
        if stripped and not stripped.startswith("#"):
            return len(lines[i]) - len(lines[i].lstrip(" "))
    raise ParamsError(f"{src}: {dotted}: empty section")


def _scalar(value: Any) -> str:
    """A YAML plain scalar that ``safe_load`` reads back as ``value``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        if "e" in text and "." not in text.split("e")[0]:  # YAML 1.1 floats need a dot
            mantissa, exponent = text.split("e")
            text = f"{mantissa}.0e{exponent}"
        return text
    if isinstance(value, str):
        dumped = yaml.safe_dump(value, default_flow_style=True, width=1 << 16)
        return dumped.removesuffix("\n").removesuffix("\n...").strip()
    raise ParamsError(f"profile value {value!r}: expected a scalar")


def _line_value(line: str) -> Any:
    """The value a ``key: value  # comment`` line gives its key."""
    try:
        return next(iter((yaml.safe_load(line.strip()) or {None: None}).values()))
    except yaml.YAMLError:
        return _MISSING


_MISSING = object()


def _with_value(line: str, value: str) -> str:
    """``line`` (``  key: old  # comment``) with its value replaced, comment kept."""
    m = _KEY_LINE.match(line.rstrip("\n"))
    assert m is not None
    rest = m["rest"]
    comment = ""
    hash_at = rest.find(" #")
    if hash_at >= 0:
        comment = rest[hash_at:].lstrip(" ")
        # keep the comment's column when the new value fits before it
        column = len(m["indent"]) + len(m["key"]) + 2 + hash_at
    head = f"{m['indent']}{m['key']}: {value}"
    if comment:
        head = head.ljust(max(column, len(head) + 1)) + comment
    return head + ("\n" if line.endswith("\n") else "")


_SECTIONS = ("data", "preprocess", "model", "loss", "train", "eval")


def _check_settings_and_build(raw: dict, src: str) -> Params:
    with untraced():  # validation is not a stage reading params
        params = _build(Params, raw, "", src)
        _check_settings(params.settings, params.seeds, src)
        _check_descriptions(params, src)
    return params


def _check_descriptions(params: Params, src: str) -> None:
    """Every setting and seed replica has a description, and nothing else has one."""
    runs = [*params.settings, *params.seeds]
    for name in runs:
        if name not in params.descriptions:
            raise ParamsError(f"{src}: descriptions.{name}: missing required key")
    for name in params.descriptions:
        if name not in runs:
            raise ParamsError(
                f"{src}: descriptions.{name}: no such setting or seed replica"
            )


def _check_settings(
    settings: dict[str, Setting], seeds: dict[str, Setting], src: str
) -> None:
    both = sorted(set(settings) & set(seeds))
    if both:
        raise ParamsError(
            f"{src}: seeds.{both[0]}: also a setting; a replica has its own name"
        )
    for name, s in {**settings, **seeds}.items():
        table = "seeds" if name in seeds else "settings"
        for key, allowed in (("dataset", DATASETS), ("masks", MASK_SOURCES)):
            if getattr(s, key) not in allowed:
                raise ParamsError(
                    f"{src}: {table}.{name}.{key}: expected one of {list(allowed)}, "
                    f"got {getattr(s, key)!r}"
                )
        if s.meanshapes < 1:
            raise ParamsError(f"{src}: {table}.{name}.meanshapes: must be >= 1")
        if len(s.subdivision) != 2 or not (
            3 <= s.subdivision[0] <= s.subdivision[1] <= 5
        ):
            raise ParamsError(
                f"{src}: {table}.{name}.subdivision: expected [start, end] levels, 3 <= start <= end"
            )
        if not s.classes:
            raise ParamsError(f"{src}: {table}.{name}.classes: empty")
    _check_twins(settings, src)
    _check_replicas(settings, seeds, src)


# What a twin may differ in: the flag and the declaration itself.
_NOT_COMPARED = ("pretrained", "twin")
# What a replica may differ in: its seed index and the declaration.
_NOT_COMPARED_REPLICA = ("seed", "replica_of")


def replica_differences(a: Setting, b: Setting) -> list[str]:
    """The fields in which settings ``a`` and ``b`` differ, but for the seed index,
    the ``replica_of`` declaration; [] = replicas of each other.
    """
    return _differences(a, b, _NOT_COMPARED_REPLICA)


def _differences(a: Setting, b: Setting, ignored: tuple[str, ...]) -> list[str]:
    """The fields of :class:`Setting` but ``ignored`` whose values differ (the whole
    record is compared, so a field added later takes part by itself)."""
    return [
        f.name
        for f in dataclasses.fields(a)
        if f.name not in ignored and getattr(a, f.name) != getattr(b, f.name)
    ]


def _check_replicas(
    settings: dict[str, Setting], seeds: dict[str, Setting], src: str
) -> None:
    for name, s in settings.items():
        if s.replica_of is not None or s.seed != 0:
            raise ParamsError(
                f"{src}: settings.{name}: seed {s.seed}, replica_of {s.replica_of!r}; a "
                "setting has seed 0 and replica_of null (its replicas go under seeds:)"
            )
    seen: dict[tuple[str, int], str] = {}
    for name, s in seeds.items():
        where = f"{src}: seeds.{name}"
        base = settings.get(s.replica_of) if s.replica_of is not None else None
        if base is None:
            raise ParamsError(
                f"{where}.replica_of: {s.replica_of!r} is not a setting (settings:)"
            )
        if s.seed < 1:
            raise ParamsError(
                f"{where}.seed: a replica's seed index is >= 1, got {s.seed}"
            )
        if (s.replica_of, s.seed) in seen:
            raise ParamsError(
                f"{where}.seed: {s.seed} already taken by {seen[s.replica_of, s.seed]!r}"
            )
        seen[s.replica_of, s.seed] = name
        diff = replica_differences(s, base)
        if diff:
            raise ParamsError(
                f"{where}: differs from {s.replica_of!r} in {diff}; a replica differs "
                "in its seed only"
            )


def twin_differences(a: Setting, b: Setting) -> list[str]:
    """The fields in which settings ``a`` and ``b`` differ, but for the pretraining
    flag and the ``twin`` declaration; [] = twins.
    """
    return _differences(a, b, _NOT_COMPARED)


def _check_twins(settings: dict[str, Setting], src: str) -> None:
    for name, s in settings.items():
        where = f"{src}: settings.{name}.twin"
        if s.twin is None:
            if not s.pretrained:
                same = [
                    o
                    for o, t in settings.items()
                    if t.pretrained and not twin_differences(s, t)
                ]
                if same:
                    raise ParamsError(
                        f"{where}: missing: the setting equals {same[0]!r} but for "
                        f"pretraining; declare `twin: {same[0]}`"
                    )
            continue
        if s.pretrained:
            raise ParamsError(f"{where}: only a `pretrained: false` setting has a twin")
        if s.twin not in settings:
            raise ParamsError(f"{where}: unknown setting {s.twin!r}")
        t = settings[s.twin]
        if not t.pretrained:
            raise ParamsError(f"{where}: {s.twin!r} is not `pretrained: true`")
        diff = twin_differences(s, t)
        if diff:
            raise ParamsError(
                f"{where}: {s.twin!r} differs in {diff}; a twin differs in pretraining only"
            )
