"""Train stages as SLURM jobs (submitit), each in a git worktree of its own; the results
come back through DVC's cache.

Usage:
  python -m tools.slurm submit [STAGES ...] [--with-evaluate] [--dir DIR]
      [--remote NAME] [--cluster slurm|local|debug] [--partition P]
      [--gpus-per-node G] [--cpus-per-task C] [--mem-gb M] [--timeout-min T]
      [--array-parallelism K] [--wait] [--allow-dirty]
  python -m tools.slurm collect [TARGETS ...] [--remote NAME] [--jobs N]
      [--allow-train]

``submit`` makes one git worktree a stage under ``DIR`` (default ``../mcmr-jobs``),
at the commit checked out here (so commit first: the collector finds a job's run
only if the stage's code, params and inputs here are the job's), and submits one
job a stage (default: every ``train@*`` of dvc.yaml; ``--with-evaluate`` adds
``evaluate@<setting>`` to its job). A job runs ``dvc repro <stage>`` in its worktree,
which restores or runs the stage's upstream first, then trains. The worktrees share
this workspace's DVC cache (``cache.dir`` in their ``.dvc/config.local``), so every
finished stage lands in one cache and in its run cache (``runs/``); with ``--remote``
each worktree keeps its own cache, runs ``dvc repro --pull`` and pushes with
``dvc push --run-cache`` instead. ``DIR`` and the cache must be on a filesystem every
node sees. One workspace a node, always: DVC's locks (``.dvc/tmp/lock``,
``.dvc/tmp/rwlock``) check process ids on one host only.

``collect`` runs here, after the jobs: it reproduces what the train stages depend
on, checks that DVC's run cache holds a finished run of every changed train stage
(else it stops, naming them, and trains nothing), then runs ``dvc repro``
(``--pull`` with ``--remote``; ``--jobs N`` through tools/repro_parallel.py), which
restores those stages ("Stage '...' is cached - skipping run, checking out outputs",
``dvc/stage/cache.py``) and runs the rest: evaluation, tables, figures, report.

DVC keeps a run of a stage in its run cache only if it can hash the stage
(``_can_hash``, ``dvc/stage/cache.py``: a command, deps and outs, all local and in
the repository, and no ``persist: true`` output) and the stage has no ``cache: false``
entry under ``outs:`` (``Stage.run`` in ``dvc/stage/__init__.py`` then saves no run).
``cache: false`` metrics and plots are fine: saving the run commits them to the
cache (``_uncached_outs``).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

TRAIN = "train"  # the foreach group of the train stages
EVALUATE = "evaluate"
_RAN = re.compile(r"^Running stage '(?P<s>[^']+)'")
_RESTORED = re.compile(r"Stage '(?P<s>[^']+)' is cached - skipping run")
_UNCHANGED = re.compile(r"Stage '(?P<s>[^']+)' didn't change, skipping")


def parse_dvc_output(text: str) -> dict[str, list[str]]:
    """Which stages DVC ran, restored from the run cache, or found unchanged.

    Args:
        text: what ``dvc repro`` printed (its INFO lines).

    Returns:
        ``{"ran": [...], "restored": [...], "unchanged": [...]}``, in DVC's order.
    """
    found: dict[str, list[str]] = {"ran": [], "restored": [], "unchanged": []}
    for line in text.splitlines():
        line = line.strip()
        for key, pattern in (
            ("ran", _RAN),
            ("restored", _RESTORED),
            ("unchanged", _UNCHANGED),
        ):
            m = pattern.search(line)
            if m and m["s"] not in found[key]:
                found[key].append(m["s"])
    return found


def _env(threads: int | None = None) -> dict[str, str]:
    env = dict(os.environ, DVC_NO_ANALYTICS="1")
    bindir = os.path.dirname(sys.executable)  # the stages' `python`
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    if threads:
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(threads)
    return env


def _stream(argv: list[str], cwd: str | Path, env: dict[str, str]) -> tuple[int, str]:
    """Run ``argv``, echoing its output; return the exit status and the output."""
    print(f"$ {' '.join(argv)}  (in {cwd})", flush=True)
    proc = subprocess.Popen(
        argv,
        cwd=cwd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines = []
    for line in proc.stdout:
        print(line, end="", flush=True)
        lines.append(line)
    return proc.wait(), "".join(lines)


def _dvc(*args: str) -> list[str]:
    return [sys.executable, "-m", "dvc", *args]


def run_job(
    worktree: str, targets: list[str], remote: str | None, threads: int | None
) -> dict[str, list[str]]:
    """One job: ``dvc repro targets`` in its worktree (then push, with a remote).

    Runs on the node, unpickled by submitit.

    Returns:
        ``parse_dvc_output`` of the repro, plus ``"targets"``.

    Raises:
        RuntimeError: ``dvc repro`` or ``dvc push`` failed.
    """
    env = _env(threads)
    pull = ["--pull"] if remote else []
    rc, out = _stream(_dvc("repro", *pull, *targets), worktree, env)
    if rc != 0:
        raise RuntimeError(f"dvc repro {' '.join(targets)} failed in {worktree}")
    if remote:
        push = _dvc("push", "--run-cache", "--with-deps", "-r", remote, *targets)
        if _stream(push, worktree, env)[0] != 0:
            raise RuntimeError(f"dvc push failed in {worktree}")
    return {"targets": targets, **parse_dvc_output(out)}


def _git(*args: str, cwd: str | Path = ".") -> str:
    return subprocess.run(
        ["git", *args], cwd=cwd, check=True, capture_output=True, text=True
    ).stdout.strip()


def _safe(name: str) -> str:
    return re.sub(r"[^\w@.-]+", "_", name)


def plan_jobs(
    stages: list[str], with_evaluate: bool
) -> tuple[list[list[str]], int, str]:
    """The jobs' targets, the largest ``train.nproc_per_node`` and the cache dir.

    Args:
        stages: ``dvc repro`` targets naming the stages (default: the train group).
        with_evaluate: add ``evaluate@<setting>`` (where dvc.yaml has it) to a job.
    """
    from dvc.repo import Repo, lock_repo

    from tools.repro_parallel import nproc_per_node

    repo = Repo()
    try:
        with lock_repo(repo):
            names = {s.addressing for s in repo.index.stages}
            jobs, nproc = [], 1
            for target in stages or [TRAIN]:
                for stage in repo.stage.collect(target):
                    nproc = max(nproc, nproc_per_node(stage))
                    job = [stage.addressing]
                    group, _, key = stage.addressing.rpartition("@")
                    evaluate = group[: -len(TRAIN)] + EVALUATE + "@" + key
                    if with_evaluate and group.endswith(TRAIN) and evaluate in names:
                        job.append(evaluate)
                    jobs.append(job)
            cache = repo.cache.local_cache_dir  # `dvc cache dir`
    finally:
        repo.close()
    return jobs, nproc, cache


def make_worktree(root: Path, path: Path, commit: str, cache: str | None) -> None:
    """A git worktree of ``root`` at ``commit``, on this DVC cache when one is given."""
    if (path / ".git").exists():
        _git("checkout", "-q", "--detach", commit, cwd=path)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        _git("worktree", "add", "-q", "--detach", str(path), commit, cwd=root)
    local = root / ".dvc" / "config.local"  # remotes and credentials set here
    if local.exists():
        shutil.copyfile(local, path / ".dvc" / "config.local")
    if cache:
        env = _env()
        subprocess.run(
            _dvc("config", "--local", "cache.dir", cache),
            cwd=path,
            env=env,
            check=True,
            capture_output=True,
        )


def _submit_capped(executor, fn, job_args: list[tuple], cap: int) -> list:
    """One job ``fn(*args)`` an entry of ``job_args``, at most ``cap`` running at once.

    For submitit's local executor, which starts every job it is given at once (SLURM
    caps an array itself, ``slurm_array_parallelism``). Returns when the last job is
    submitted.
    """
    submitted: list = []
    for args in job_args:
        while sum(not job.done() for job in submitted) >= cap:
            time.sleep(0.5)
        submitted.append(executor.submit(fn, *args))
    return submitted


def submit(args: argparse.Namespace) -> int:
    root = Path(_git("rev-parse", "--show-toplevel"))
    status = _git("status", "--porcelain", "--untracked-files=no", cwd=root)
    # dvc.lock and DVC's .gitignore entries do not enter a stage's run-cache key
    dirty = "\n".join(
        line
        for line in status.splitlines()
        if Path(line[3:]).name not in ("dvc.lock", ".gitignore")
    )
    if dirty and not args.allow_dirty:
        print(
            "error: uncommitted changes (the jobs run the last commit, and the "
            f"collector would not find their runs):\n{dirty}",
            file=sys.stderr,
        )
        return 2
    commit = _git("rev-parse", "HEAD", cwd=root)
    jobs, nproc, cache = plan_jobs(args.stages, args.with_evaluate)
    if not args.no_upstream:
        # once here, so that every job restores the same upstream outputs (jobs
        # computing it each could differ from one another, and from the collector)
        rc = _repro_upstream([s for job in jobs for s in job], args.remote)
        if rc != 0:
            return rc
    jobs_dir = Path(args.dir or root.parent / "mcmr-jobs").resolve()
    worktrees = []
    for targets in jobs:
        wt = jobs_dir / _safe(targets[0])
        make_worktree(root, wt, commit, None if args.remote else cache)
        worktrees.append(str(wt))

    import submitit

    from tools import slurm  # run_job by its module's name, also under `python -m`

    executor = submitit.AutoExecutor(
        folder=jobs_dir / "submitit" / "%j", cluster=args.cluster
    )
    gpus = args.gpus_per_node if args.gpus_per_node is not None else nproc
    params = {"name": "mcmr-train", "timeout_min": args.timeout_min, "nodes": 1}
    params["tasks_per_node"] = 1  # torchrun (train.nproc_per_node) starts the ranks
    if executor.cluster == "slurm":
        params["gpus_per_node"] = gpus
        if args.partition:
            params["slurm_partition"] = args.partition
        if args.array_parallelism:
            params["slurm_array_parallelism"] = args.array_parallelism
    if args.cpus_per_task:
        params["cpus_per_task"] = args.cpus_per_task
    if args.mem_gb:
        params["mem_gb"] = args.mem_gb
    executor.update_parameters(**params)
    threads = max(1, args.cpus_per_task // nproc) if args.cpus_per_task else None
    job_args = [worktrees, jobs, [args.remote] * len(jobs), [threads] * len(jobs)]
    if executor.cluster == "local" and args.array_parallelism:
        submitted = _submit_capped(
            executor, slurm.run_job, list(zip(*job_args)), args.array_parallelism
        )
    else:
        submitted = executor.map_array(slurm.run_job, *job_args)
    for job, targets, wt in zip(submitted, jobs, worktrees):
        print(f"job {job.job_id}: {' '.join(targets)} in {wt}", flush=True)
    remote = f" --remote {args.remote}" if args.remote else ""
    if not (args.wait or executor.cluster in ("local", "debug")):
        print(f"then, when they are done: python -m tools.slurm collect{remote}")
        return 0
    failed = 0
    for job, targets in zip(submitted, jobs):
        try:
            res = job.result()
        except Exception as exc:  # noqa: BLE001 - submitit re-raises the job's error
            failed += 1
            print(f"job {job.job_id} ({targets[0]}) FAILED: {exc}", file=sys.stderr)
            continue
        print(
            f"job {job.job_id} ({targets[0]}): ran {', '.join(res['ran']) or '-'}; "
            f"restored {', '.join(res['restored']) or '-'}",
            flush=True,
        )
    if failed:
        return 1
    print(f"next: python -m tools.slurm collect{remote}")
    return 0


def missing_runs(stages: list[str], remote: str | None) -> dict[str, str]:
    """The changed stages of ``stages`` that DVC's run cache cannot restore.

    Args:
        stages: stage addressings; their deps must be in the workspace.
        remote: a DVC remote to fetch the run cache (``runs/``) from first; its
            entries then count, the outputs themselves come with ``dvc repro --pull``.

    Returns:
        stage -> why.
    """
    from dvc.repo import Repo, lock_repo
    from dvc.stage.cache import _can_hash

    repo = Repo()
    missing = {}
    try:
        with lock_repo(repo):
            if remote:
                repo.stage_cache.pull(remote)
            for name in stages:
                (stage,) = repo.stage.collect(name)
                if not stage.changed():
                    continue
                if not _can_hash(stage):
                    missing[name] = (
                        "DVC cannot run-cache it (a persist: true or non-local "
                        "output, or no deps or outs)"
                    )
                    continue
                if any(
                    not o.use_cache
                    for o in stage.outs
                    if not (o.is_metric or o.is_plot)
                ):
                    missing[name] = "a cache: false output: DVC saves no run of it"
                    continue
                stage.save_deps()  # the run cache's key: the deps' hashes here
                # the entry itself, not StageCache.restore(dry=True): with the deps
                # saved, restore takes a stage that has an entry in dvc.lock for
                # unchanged and checks the outputs of that entry (an earlier run's)
                run = repo.stage_cache._load(stage)
                found = run is not None and (
                    bool(remote)  # the outputs come with `dvc repro --pull`
                    or repo.stage_cache._create_stage(run, stage.wdir).outs_cached()
                )
                if not found:
                    missing[name] = "no finished run in the run cache"
    finally:
        repo.close()
    return missing


def _graph(targets: list[str]) -> list:
    from tools.repro_parallel import read_plan

    return read_plan(targets, check_status=False)


def _repro_upstream(stages: list[str], remote: str | None, push: bool = True) -> int:
    """``dvc repro`` what ``stages`` depend on, here (and push it, with a remote)."""
    upstream = [n.name for n in _graph(stages) if n.name not in set(stages)]
    if not upstream:
        return 0
    pull = ["--pull"] if remote else []
    rc, _ = _stream(_dvc("repro", *pull, *upstream), ".", _env())
    if rc == 0 and remote and push:
        push_argv = _dvc("push", "--run-cache", "-r", remote, *upstream)
        rc, _ = _stream(push_argv, ".", _env())
    return rc


def _default_remote() -> str | None:
    from dvc.repo import Repo

    repo = Repo()
    try:
        return repo.config["core"].get("remote")
    finally:
        repo.close()


def collect(args: argparse.Namespace) -> int:
    targets = args.targets or ["dvc.yaml"]
    if args.remote and _default_remote() != args.remote:
        # `dvc repro --pull` pulls the run cache and the outputs from the default one
        print(
            f"error: make {args.remote!r} the default remote first: "
            f"dvc remote default --local {args.remote}",
            file=sys.stderr,
        )
        return 2
    nodes = _graph(targets)
    trains = [n for n in nodes if n.name.split(":")[-1].startswith(TRAIN + "@")]
    train_names = {n.name for n in trains}
    env = _env()
    pull = ["--pull"] if args.remote else []
    # the data the train stages read, so that their hashes can be taken
    rc = _repro_upstream(sorted(train_names), args.remote, push=False)
    if rc != 0:
        return rc
    if not args.allow_train:
        missing = missing_runs(sorted(train_names), args.remote)
        if missing:
            print(
                "error: no run to restore for these train stages (their job failed, "
                "has not finished, or ran other code or params); nothing trained:",
                file=sys.stderr,
            )
            for name, why in missing.items():
                print(f"  {name}: {why}", file=sys.stderr)
            return 1
    if args.jobs and args.jobs > 1:
        argv = [sys.executable, "-m", "tools.repro_parallel", "--jobs", str(args.jobs)]
        argv += ["--show-logs", *pull, *targets]
    else:
        argv = _dvc("repro", *pull, *targets)
    rc, out = _stream(argv, ".", env)
    found = parse_dvc_output(out)
    trained = [s for s in found["ran"] if s in train_names]
    print(
        f"collect: restored from the run cache: {', '.join(found['restored']) or '-'}"
        f"\ncollect: ran: {', '.join(found['ran']) or '-'}",
        flush=True,
    )
    if rc != 0:
        return rc
    if trained and not args.allow_train:
        print(f"error: trained {', '.join(trained)}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.slurm")
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("submit", help="one job a train stage, each in a worktree")
    s.add_argument("stages", nargs="*", help="dvc targets (default: train)")
    s.add_argument("--with-evaluate", action="store_true")
    s.add_argument("--dir", help="where the worktrees go (shared filesystem)")
    s.add_argument("--remote", help="DVC remote: push there instead of a shared cache")
    s.add_argument("--cluster", default="slurm", choices=["slurm", "local", "debug"])
    s.add_argument("--partition")
    s.add_argument("--gpus-per-node", type=int, help="default: train.nproc_per_node")
    s.add_argument("--cpus-per-task", type=int)
    s.add_argument("--mem-gb", type=int)
    s.add_argument("--timeout-min", type=int, default=24 * 60)
    s.add_argument("--array-parallelism", type=int)
    s.add_argument("--wait", action="store_true", help="wait for the jobs")
    s.add_argument("--allow-dirty", action="store_true")
    s.add_argument(
        "--no-upstream",
        action="store_true",
        help="do not reproduce the jobs' upstream here first",
    )
    c = sub.add_parser("collect", help="restore the jobs' stages, run the rest")
    c.add_argument("targets", nargs="*", help="dvc repro targets (default: dvc.yaml)")
    c.add_argument("--remote", help="the DVC remote the jobs pushed to")
    c.add_argument("--jobs", type=int, default=1, help="through tools.repro_parallel")
    c.add_argument(
        "--allow-train", action="store_true", help="train what has no finished run"
    )
    args = parser.parse_args(argv)
    return submit(args) if args.command == "submit" else collect(args)


if __name__ == "__main__":
    sys.exit(main())
