"""A no-op `dvc repro`: how long DVC takes to find that nothing needs to run.

Usage: python benchmarks/noop_repro.py [--repo .] [--repeats 3] [--stage report]
       [--profile] [--json]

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

from pipeline.perf import cpu_model

# the profiled parts: (label, the functions whose cumulative time it is)
PARTS = (
    ("folder hashing (dvc_data tree builds)", ("dvc_data/hashfile/build.py", "build")),
    (".dvcignore matching (within the hashing)", ("dvc/ignore.py", "__call__")),
    ("params.yaml reads", ("dvc/dependency/param.py", "read_params")),
    ("the index (dvc.yaml, dvc.lock)", ("dvc/repo/__init__.py", "index")),
)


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", type=Path, default=Path("."))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stage", default="report", help="the one-stage baseline's stage")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    args = ap.parse_args()
    repo, dvc = args.repo.resolve(), _dvc()
    status = subprocess.run(
        [dvc, "status", "--json", "dvc.yaml"], cwd=repo, capture_output=True, text=True
    )
    if status.returncode != 0 or json.loads(status.stdout or "{}"):
        raise SystemExit(
            f"error: {repo}: dvc status is not clean; run the graph first (make repro)"
        )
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
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
