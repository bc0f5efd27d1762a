"""A no-op `dvc repro`: how long DVC takes to find that nothing needs to run.

Usage: python benchmarks/noop_repro.py [--repo .] [--repeats 3] [--stage report]
       [--profile] [--cut STAGE,...|all] [--json]

Run it in a workspace where the graph has run (after `make repro`): it first checks that
`dvc status` is clean, then times ``dvc repro`` (the whole root pipeline, nothing to
run) ``--repeats`` times, and as its baseline, in the same run, ``dvc repro
--single-item <stage>`` (default ``report``: one stage's check, DVC's start-up, its
index of the graph and the lock file, without the other stages). It prints each time, the medians and their
ratio. ``--profile`` also runs the no-op once under DVC's own profiler
(``--cprofile-dump``) and prints the share of the profiled time in each part: hashing
the folder dependencies and outputs (``dvc_data``'s tree builds, the state database and
the ``.dvcignore`` matching inside them), reading the params, building the index.
``--json``: also one JSON object, the last line of stdout. DVC's status pass runs on
one thread; the machine's CPU is printed with the figures.

``--cut import_masks,preprocess`` (template names of ``dvc.yaml``, or ``all``) measures what
the named stages' data-folder dependencies cost: each dependency under
:data:`CUT_FOLDERS` becomes that folder's ``meta.json``, ``dvc commit -f dvc.yaml``
records the edited graph (nothing reruns), and the no-op of that graph is timed. The
workspace's ``dvc.yaml`` and ``dvc.lock`` are put back afterwards, byte for byte; their
copies wait in ``.dvc/tmp/noop_repro/`` until then, so that a killed run can be undone
by hand (the benchmark refuses to start while they are there).
"""

from __future__ import annotations

import argparse
import json
import pstats
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from pipeline.perf import cpu_model

# the profiled parts: (label, the functions whose cumulative time it is)
PARTS = (
    ("folder hashing (dvc_data tree builds)", ("dvc_data/hashfile/build.py", "build")),
    (".dvcignore matching (within the hashing)", ("dvc/ignore.py", "__call__")),
    ("params.yaml reads", ("dvc/dependency/param.py", "read_params")),
    ("the index (dvc.yaml, dvc.lock)", ("dvc/repo/__init__.py", "index")),
)

# the data folders that hold a file per object: what --cut replaces by their meta.json
CUT_FOLDERS = ("data/source/", "data/masks/")
BACKUP = Path(".dvc/tmp/noop_repro")  # dvc.yaml and dvc.lock during a --cut run


def cut_deps(spec: dict, names: list[str]) -> tuple[dict, list[str]]:
    """``dvc.yaml`` content with the data-folder deps of stages ``names`` cut down.

    Args:
        spec: the parsed ``dvc.yaml``.
        names: stage names as ``dvc.yaml`` writes them (a ``foreach`` template's name
            stands for all its stages), or ``["all"]``.

    Returns:
        A new spec, in which each dependency of a named stage under
        :data:`CUT_FOLDERS` is ``<folder>/meta.json``, and the cuts as
        ``"<stage>: <folder>"``.

    Raises:
        SystemExit: a name that is no stage, or a named stage without such a dependency.
    """
    stages = spec.get("stages", {})
    wanted = list(stages) if names == ["all"] else names
    unknown = [n for n in wanted if n not in stages]
    if unknown:
        raise SystemExit(
            f"error: --cut: no stage {unknown} in dvc.yaml; known: {list(stages)}"
        )
    out = {**spec, "stages": dict(stages)}
    cuts = []
    for name in wanted:
        definition = dict(stages[name])
        body = dict(definition.get("do", definition))
        deps = []
        for dep in body.get("deps", []):
            # the collection folder itself (data/<kind>/<name>), not a file in it
            if (
                isinstance(dep, str)
                and dep.startswith(CUT_FOLDERS)
                and len(Path(dep).parts) == 3
            ):
                cuts.append(f"{name}: {dep}")
                dep = f"{dep}/meta.json"
            deps.append(dep)
        body["deps"] = deps
        out["stages"][name] = {**definition, "do": body} if "do" in definition else body
    if not cuts:
        raise SystemExit(
            f"error: --cut {','.join(names)}: no dependency under {CUT_FOLDERS}"
        )
    return out, cuts


def _dvc() -> str:
    found = Path(sys.executable).with_name("dvc")
    return str(found) if found.exists() else (shutil.which("dvc") or "dvc")


def _timed(cmd: list[str], repo: Path) -> float:
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=repo, capture_output=True, text=True)
    took = time.perf_counter() - t0
    if out.returncode != 0:
        raise SystemExit(
            f"error: {' '.join(cmd)} exited {out.returncode}:\n{out.stderr}"
        )
    if "Running stage" in out.stdout:
        raise SystemExit(
            f"error: {' '.join(cmd)} ran a stage: not a no-op\n{out.stdout}"
        )
    return took


def _profile(repo: Path) -> dict[str, float]:
    """Share of the profiled no-op in each of :data:`PARTS`, and its total seconds."""
    with tempfile.TemporaryDirectory() as tmp:
        dump = Path(tmp) / "noop.prof"
        cmd = [_dvc(), "repro", "--cprofile-dump", str(dump)]
        subprocess.run(cmd, cwd=repo, capture_output=True, check=True)
        stats = pstats.Stats(str(dump)).stats  # (file, line, name) -> (.., ct, ..)
    total = max(v[3] for v in stats.values())
    shares = {}
    for label, (file, name) in PARTS:
        cum = [v[3] for (f, _, n), v in stats.items() if f.endswith(file) and n == name]
        shares[label] = max(cum, default=0.0) / total
    return {"profiled_s": total, **shares}


def _clean(repo: Path, dvc: str) -> bool:
    out = subprocess.run(
        [dvc, "status", "--json", "dvc.yaml"], cwd=repo, capture_output=True, text=True
    )
    return out.returncode == 0 and not json.loads(out.stdout or "{}")


def _measure(repo: Path, dvc: str, args: argparse.Namespace) -> dict:
    """Time the no-op and the baseline, print them, profile if asked."""
    noop = [_timed([dvc, "repro"], repo) for _ in range(args.repeats)]
    one = [
        _timed([dvc, "repro", "--single-item", args.stage], repo)
        for _ in range(args.repeats)
    ]
    m_noop, m_one = statistics.median(noop), statistics.median(one)
    print(f"cpu: {cpu_model()}; threads: 1 (DVC's status pass)")
    print(
        f"no-op dvc repro: {', '.join(f'{t:.2f}' for t in noop)} s (median {m_noop:.2f})"
    )
    print(
        f"baseline, dvc repro --single-item {args.stage}: "
        f"{', '.join(f'{t:.2f}' for t in one)} s (median {m_one:.2f})"
    )
    print(f"ratio: {m_noop / m_one:.2f}")
    result = {
        "noop_s": round(m_noop, 3),
        "one_stage_s": round(m_one, 3),
        "ratio": round(m_noop / m_one, 3),
        "threads": 1,
    }
    if args.profile:
        prof = _profile(repo)
        print(f"profiled no-op: {prof['profiled_s']:.2f} s (cProfile slows it down)")
        for label, _ in PARTS:
            print(f"  {label}: {100 * prof[label]:.0f} %")
        result["profile"] = {k: round(v, 3) for k, v in prof.items()}
    return result


def _measure_cut(repo: Path, dvc: str, args: argparse.Namespace) -> dict:
    """:func:`_measure` on the graph with ``args.cut``'s dependencies cut, then undo."""
    backup = repo / BACKUP
    if backup.exists():
        raise SystemExit(
            f"error: {backup} holds dvc.yaml and dvc.lock from a --cut run that did not "
            "finish: copy them back over the workspace's, then delete the folder"
        )
    files = [repo / "dvc.yaml", repo / "dvc.lock"]
    saved = {f: f.read_bytes() for f in files}
    spec, cuts = cut_deps(yaml.safe_load(saved[files[0]]), args.cut.split(","))
    backup.mkdir(parents=True)
    for f in files:
        (backup / f.name).write_bytes(saved[f])
    try:
        files[0].write_text(yaml.safe_dump(spec, sort_keys=False))
        subprocess.run(
            [dvc, "commit", "-f", "-q", "dvc.yaml"],
            cwd=repo,
            check=True,
            capture_output=True,
        )
        if not _clean(repo, dvc):
            raise SystemExit("error: the cut graph is not clean after dvc commit")
        print(f"cut to meta.json: {'; '.join(cuts)}")
        result = _measure(repo, dvc, args)
    finally:
        for f in files:
            f.write_bytes(saved[f])
        shutil.rmtree(backup)
    return {**result, "cut": cuts}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", type=Path, default=Path("."))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stage", default="report", help="the one-stage baseline's stage")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument(
        "--cut",
        help="stages (dvc.yaml names, comma-separated, or all) whose data "
        "folder deps are cut to meta.json for the measurement",
    )
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    args = ap.parse_args()
    repo, dvc = args.repo.resolve(), _dvc()
    if not _clean(repo, dvc):
        raise SystemExit(
            f"error: {repo}: dvc status is not clean; run the graph first (make repro)"
        )
    result = _measure_cut(repo, dvc, args) if args.cut else _measure(repo, dvc, args)
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
