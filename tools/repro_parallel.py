"""Run the DVC graph up to N stages at a time, every stage through DVC itself.

Usage: python -m tools.repro_parallel [--jobs N|auto] [--pull] [--launch-all]
           [--show-logs] [--summary FILE] [targets ...] [--dvcfile seeds/dvc.yaml]

The graph is DVC's own (``Repo().index.graph``, the stages of ``targets``, default
``dvc.yaml``, and everything upstream of them, frozen stages cut off as ``dvc repro``
does). One pass of ``dvc status`` over those stages, in this process, says which are
changed; a stage is launched when it is changed or when something upstream of it is
launched, and then only after everything it depends on is done. Each launch is
``dvc --wait-for-lock repro --single-item <stage>`` (through ``tools/dvc_guard.py``):
DVC releases the repository lock while a stage's command runs and takes it again to
commit and write ``dvc.lock``, so stages run side by side and every one lands in
``dvc.lock``. A launched stage whose upstream came out unchanged is a no-op in DVC.

Resources: each job gets ``OMP_NUM_THREADS = MKL_NUM_THREADS = max(1, cores // N)``.
GPUs are ``CUDA_VISIBLE_DEVICES`` when it is set (so it also overrides the count),
else those ``nvidia-smi -L`` lists; with GPUs each job gets its own
(``CUDA_VISIBLE_DEVICES``, the least loaded), and a stage whose params give
``train.nproc_per_node > 1`` (params.yaml, as DVC records it) takes that many GPUs
and as many of the N slots. ``--jobs auto``: one job a GPU, else one a core, at most
``MAX_AUTO_JOBS``.

A failed stage stops what depends on it, not the rest; the exit status is then 1 and
the last line names the failed stages and the ones skipped because of them. Each
stage's output goes to ``.dvc/tmp/repro_parallel/<stage>.log`` (printed in full with
``--show-logs``, its tail on failure); ``--summary FILE`` writes what became of each
stage of the plan as JSON (:meth:`Runner.summary`). SIGINT/SIGTERM stop the running
stages (DVC writes no ``dvc.lock`` entry for a stage cut short) and exit 128 + the
signal; a second run finishes the graph.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import IO

GUARD = Path(__file__).resolve().with_name("dvc_guard.py")
LOG_DIR = Path(".dvc/tmp/repro_parallel")
MAX_AUTO_JOBS = 8  # more stages side by side gain little: the graph is ~20 wide
GRACE_S = 30.0  # after SIGTERM, how long the stages get to stop before SIGKILL
TAIL_LINES = 20


@dataclasses.dataclass
class Node:
    """One stage of the plan."""

    name: str  # DVC's addressing: ``train@cub_n1``, ``seeds/dvc.yaml:claims``
    deps: frozenset[str]  # the stages it depends on (those in the plan)
    changed: bool  # `dvc status` lists it
    nproc: int = 1  # train.nproc_per_node of its params (1 when it has none)
    launch: bool = False  # changed, or something upstream is launched


def nproc_per_node(stage) -> int:
    """``train.nproc_per_node`` as a DVC stage's params give it.

    Args:
        stage: a ``dvc.stage.PipelineStage``; its ``params:`` list ``train`` (or
            ``train.nproc_per_node``) when it launches that many processes.

    Returns:
        The value, 1 when the stage's params do not have it.
    """
    for dep in stage.params:
        train = dep.read_params(flatten=False).get("train")
        if isinstance(train, dict) and "nproc_per_node" in train:
            return int(train["nproc_per_node"])
    return 1


def read_plan(targets: Iterable[str], check_status: bool = True) -> list[Node]:
    """The stages ``dvc repro targets`` would go through, in DVC's order.

    Args:
        targets: ``dvc repro`` targets (dvc.yaml files, stage names, foreach groups).
        check_status: ask DVC which stages are changed; False counts all as changed.

    Returns:
        The nodes, every stage after the stages it depends on; ``launch`` set.
    """
    import networkx as nx
    from dvc.repo import Repo, lock_repo
    from dvc.repo.graph import get_subgraph_of_nodes
    from dvc.repo.reproduce import collect_stages, get_active_graph

    repo = Repo(_wait_for_lock=True)
    try:
        with lock_repo(repo):
            stages = collect_stages(repo, list(targets))
            graph = get_subgraph_of_nodes(get_active_graph(repo.index.graph), stages)
            nodes = []
            for stage in nx.dfs_postorder_nodes(graph):
                nodes.append(
                    Node(
                        name=stage.addressing,
                        deps=frozenset(d.addressing for d in graph.successors(stage)),
                        changed=bool(stage.status()) if check_status else True,
                        nproc=nproc_per_node(stage),
                    )
                )
    finally:
        repo.close()
    launched: set[str] = set()
    for node in nodes:
        node.launch = node.changed or bool(node.deps & launched)
        if node.launch:
            launched.add(node.name)
    return nodes


def cpu_count() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def visible_gpus(env: dict[str, str] | None = None) -> list[str]:
    """The GPU ids jobs are given: ``CUDA_VISIBLE_DEVICES`` when set, else nvidia-smi's.

    ``CUDA_VISIBLE_DEVICES`` set but empty, or ``-1``, means no GPU.
    """
    env = os.environ if env is None else env
    if "CUDA_VISIBLE_DEVICES" in env:
        ids = [g.strip() for g in env["CUDA_VISIBLE_DEVICES"].split(",") if g.strip()]
        return [] if ids[:1] == ["-1"] else ids
    if shutil.which("nvidia-smi") is None:
        return []
    try:
        out = subprocess.run(
            ["nvidia-smi", "-L"], capture_output=True, text=True, timeout=30
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [str(i) for i, _ in enumerate(re.findall(r"^GPU \d+", out, re.M))]


def auto_jobs(cores: int, gpus: list[str]) -> int:
    """``--jobs auto``: one job a GPU, else one a core up to MAX_AUTO_JOBS."""
    return len(gpus) if gpus else max(1, min(cores, MAX_AUTO_JOBS))


def _log_path(name: str) -> Path:
    return LOG_DIR / (re.sub(r"[^\w@.-]+", "_", name) + ".log")


def _outcome(log: Path) -> str:
    """How DVC got a finished stage's outputs, from its log."""
    text = log.read_text(errors="replace") if log.exists() else ""
    if "is cached - skipping run" in text:
        return "restored from the run cache"
    if "Running stage" in text:
        return "ran"
    if "didn't change, skipping" in text:
        return "unchanged"
    return "done"


def _write_json(path: Path, data: dict) -> None:
    """``data`` to ``path`` through a temporary file and a rename: whole or absent."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _tail(log: Path, n: int = TAIL_LINES) -> str:
    lines = log.read_text(errors="replace").splitlines() if log.exists() else []
    return "\n".join("    " + line for line in lines[-n:])


@dataclasses.dataclass
class _Job:
    node: Node
    proc: subprocess.Popen
    log: Path
    gpus: list[str]
    slots: int
    start: float


class Progress:
    """Which stages run, are done, failed and skipped, with the elapsed time.

    A live table on a terminal (rich), plain lines otherwise.
    """

    def __init__(self, out: IO[str] = sys.stdout) -> None:
        self.t0 = time.monotonic()
        self.out = out
        self.live = None
        self.running: dict[str, tuple[float, str]] = {}
        self.counts = {"done": 0, "failed": 0, "skipped": 0}
        self.total = 0
        if out.isatty():
            from rich.console import Console
            from rich.live import Live

            self.live = Live(
                self._render(), console=Console(file=out), refresh_per_second=4
            )
            self.live.start()

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def line(self, text: str) -> None:
        stamped = f"[{self.elapsed():7.1f}s] {text}"
        if self.live is not None:
            self.live.console.print(stamped, markup=False, highlight=False)
            self.live.update(self._render())
        else:
            print(stamped, file=self.out, flush=True)

    def started(self, name: str, what: str) -> None:
        self.running[name] = (time.monotonic(), what)
        self.line(f"start   {name}{what}")

    def ended(self, name: str, state: str, text: str) -> None:
        self.running.pop(name, None)
        self.counts[state] += 1
        self.line(text)

    def tick(self) -> None:
        if self.live is not None:
            self.live.update(self._render())

    def _render(self):
        from rich.table import Table

        now = time.monotonic()
        table = Table(box=None, show_header=False, pad_edge=False)
        for name, (t, what) in self.running.items():
            table.add_row("running", name + what, f"{now - t:6.0f} s")
        c = self.counts
        table.add_row(
            "",
            f"{c['done']} done, {c['failed']} failed, {c['skipped']} skipped, "
            f"{len(self.running)} running of {self.total}",
            f"{now - self.t0:6.0f} s",
        )
        return table

    def close(self) -> None:
        if self.live is not None:
            self.live.update(self._render())
            self.live.stop()


class Runner:
    """Launches the plan's stages in dependency order, up to ``jobs`` slots at once."""

    def __init__(
        self,
        nodes: list[Node],
        jobs: int,
        cores: int,
        gpus: list[str],
        pull: bool = False,
        show_logs: bool = False,
        progress: Progress | None = None,
        summary_path: Path | None = None,
    ) -> None:
        self.nodes = {n.name: n for n in nodes}
        self.dependants: dict[str, set[str]] = {name: set() for name in self.nodes}
        for node in nodes:
            for dep in node.deps:
                self.dependants[dep].add(node.name)
        # the longest chain below a stage first (the critical path), then the stages
        # that take more slots, else DVC's order
        height: dict[str, int] = {}
        for node in reversed(nodes):
            height[node.name] = 1 + max(
                (height[d] for d in self.dependants[node.name]), default=0
            )
        rank = {n.name: i for i, n in enumerate(nodes)}
        self.order = sorted(
            (n.name for n in nodes if n.launch),
            key=lambda s: (-height[s], -self.nodes[s].nproc, rank[s]),
        )
        self.jobs = jobs
        self.threads = max(1, cores // jobs)
        self.gpu_load = dict.fromkeys(gpus, 0)
        self.pull = pull
        self.show_logs = show_logs
        self.summary_path = summary_path
        self.progress = progress or Progress()
        self.state = {name: "pending" for name in self.order}
        self.running: dict[str, _Job] = {}
        self.failed: list[str] = []
        self.skipped: dict[str, str] = {}  # stage -> the failed stage it needed
        self.ended: dict[str, dict] = {}  # stage -> its outcome, seconds and log
        self.up_to_date = [n.name for n in nodes if not n.launch]
        self.signum = 0  # the signal that stops the run
        self.stopping = False
        self.forced = False  # a second signal: SIGKILL at once

    def _slots(self, node: Node) -> int:
        return min(max(1, node.nproc), self.jobs)

    def _gpu_count(self, node: Node) -> int:
        return max(1, node.nproc) if self.gpu_load else 0

    def _ready(self, name: str) -> bool:
        return all(
            self.state.get(dep, "done") == "done" for dep in self.nodes[name].deps
        )

    def _launch(self, node: Node) -> None:
        ngpu = self._gpu_count(node)
        gpus = sorted(self.gpu_load, key=lambda g: self.gpu_load[g])[:ngpu]
        for g in gpus:
            self.gpu_load[g] += 1
        env = dict(os.environ)
        env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(self.threads)
        env["REPRO_PARALLEL_PARENT"] = str(os.getpid())
        bindir = os.path.dirname(sys.executable)
        if env.get("PATH", "").split(os.pathsep)[0] != bindir:
            env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
        if self.gpu_load:
            env["CUDA_VISIBLE_DEVICES"] = ",".join(gpus)
        args = ["--wait-for-lock", "repro", "--single-item", node.name]
        if self.pull:
            args.append("--pull")
        log = _log_path(node.name)
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "w") as fh:
            fh.write(f"$ dvc {' '.join(args)}\n")
            fh.flush()
            proc = subprocess.Popen(
                [sys.executable, str(GUARD), *args],
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,  # its own process group, off the terminal
            )
        self.running[node.name] = _Job(
            node, proc, log, gpus, self._slots(node), time.monotonic()
        )
        self.state[node.name] = "running"
        what = f" [GPU {','.join(gpus)}]" if gpus else ""
        self.progress.started(node.name, what)

    def _skip_dependants(self, failed: str) -> None:
        todo = list(self.dependants[failed])
        while todo:
            name = todo.pop()
            if self.state.get(name) == "pending":
                self.state[name] = "skipped"
                self.skipped[name] = failed
                self.progress.ended(name, "skipped", f"skip    {name} (needs {failed})")
                todo.extend(self.dependants[name])

    def _fail(self, name: str, why: str, log: Path | None = None) -> None:
        self.state[name] = "failed"
        self.failed.append(name)
        text = f"FAILED  {name} ({why})"
        if log is not None:
            text += f"; log {log}\n{_tail(log)}"
        self.progress.ended(name, "failed", text)
        self._skip_dependants(name)

    def _reap(self) -> None:
        for name, job in list(self.running.items()):
            rc = job.proc.poll()
            if rc is None:
                continue
            del self.running[name]
            for g in job.gpus:
                self.gpu_load[g] -= 1
            took = time.monotonic() - job.start
            if self.show_logs:
                self.progress.line(f"log of {name}:\n{_tail(job.log, 10**6)}")
            self.ended[name] = {"seconds": round(took, 1), "log": str(job.log)}
            if rc == 0:
                self.state[name] = "done"
                outcome = _outcome(job.log)
                self.ended[name]["outcome"] = outcome
                self.progress.ended(
                    name, "done", f"done    {name} ({took:.1f} s, {outcome})"
                )
            elif self.signum:
                self.state[name] = "interrupted"
                self.progress.line(f"stopped {name} ({took:.1f} s)")
            else:
                self._fail(name, f"{took:.1f} s, exit {rc}", job.log)

    def _fill(self) -> None:
        free = self.jobs - sum(job.slots for job in self.running.values())
        for name in self.order:
            if free <= 0:
                break
            node = self.nodes[name]
            if self.state[name] != "pending" or not self._ready(name):
                continue
            if self._gpu_count(node) > len(self.gpu_load):
                self._fail(
                    name,
                    f"needs {node.nproc} GPUs (train.nproc_per_node), "
                    f"{len(self.gpu_load)} visible",
                )
                continue
            if self._slots(node) <= free:
                self._launch(node)
                free -= self._slots(node)

    def _on_signal(self, signum: int, frame: object) -> None:
        # only flags here: the loop in run() does the work (no I/O in a handler)
        self.forced = bool(self.signum)
        self.signum = self.signum or signum

    def _stop(self) -> None:
        """First look at a signal: SIGTERM each guard, which stops its command."""
        self.stopping = True
        name = signal.Signals(self.signum).name
        self.progress.line(f"{name}: stopping the running stages")
        for job in self.running.values():
            try:
                os.kill(job.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass

    def _kill(self, sig: int) -> None:
        for job in self.running.values():
            try:
                os.killpg(job.proc.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass

    def run(self) -> int:
        """Run the plan; 0 when every launched stage succeeded."""
        old = {
            s: signal.signal(s, self._on_signal)
            for s in (signal.SIGINT, signal.SIGTERM)
        }
        self.progress.total = len(self.order)
        try:
            deadline = 0.0
            while self.running or (
                not self.signum and "pending" in self.state.values()
            ):
                if self.signum and not self.stopping:
                    self._stop()
                    deadline = time.monotonic() + GRACE_S
                self._reap()
                if self.signum:
                    if self.forced or time.monotonic() > deadline:
                        self._kill(signal.SIGKILL)
                else:
                    self._fill()
                self.progress.tick()
                time.sleep(0.05)
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)
        return self._summary()

    def summary(self) -> dict:
        """What became of each stage of the plan: ``{"elapsed_s", "stages": {name:
        {"state", ...}}}``. ``state`` is ``up to date`` (not launched: `dvc status`
        listed neither it nor anything upstream), ``done``, ``failed``, ``skipped``
        (with ``needs``: the failed stage upstream), ``interrupted`` or ``pending``
        (a run stopped by a signal); a launched stage that ended also has
        ``seconds``, ``log`` and, when done, ``outcome`` (``ran``, ``restored from
        the run cache``, ``unchanged``: how DVC got its outputs)."""
        stages: dict[str, dict] = {n: {"state": "up to date"} for n in self.up_to_date}
        for name, state in self.state.items():
            stages[name] = {"state": state, **self.ended.get(name, {})}
            if name in self.skipped:
                stages[name]["needs"] = self.skipped[name]
        return {"elapsed_s": round(self.progress.elapsed(), 1), "stages": stages}

    def _summary(self) -> int:
        if self.summary_path is not None:
            _write_json(self.summary_path, self.summary())
        c = self.progress.counts
        self.progress.line(
            f"finished: {c['done']} done, {c['failed']} failed, "
            f"{c['skipped']} skipped in {self.progress.elapsed():.1f} s"
        )
        self.progress.close()
        if self.signum:
            left = [n for n, s in self.state.items() if s in ("pending", "interrupted")]
            print(
                f"interrupted ({signal.Signals(self.signum).name}); not finished: "
                + (", ".join(left) or "none"),
                file=sys.stderr,
            )
            return 128 + self.signum
        if self.failed:
            msg = "error: failed: " + ", ".join(self.failed)
            if self.skipped:
                msg += "; skipped because of them: " + ", ".join(self.skipped)
            print(msg, file=sys.stderr)
            return 1
        return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.repro_parallel",
        description="dvc repro, up to N stages at a time (each one `dvc repro "
        "--single-item`).",
    )
    parser.add_argument(
        "targets", nargs="*", help="dvc repro targets (default: dvc.yaml)"
    )
    parser.add_argument(
        "--dvcfile", action="append", default=[], help="a dvc.yaml to reproduce"
    )
    parser.add_argument(
        "-j", "--jobs", default="auto", help="stages at a time, or auto (the default)"
    )
    parser.add_argument(
        "--pull", action="store_true", help="dvc repro --pull (restore from a remote)"
    )
    parser.add_argument(
        "--launch-all",
        action="store_true",
        help="launch every stage instead of only the changed ones and their dependants",
    )
    parser.add_argument(
        "--show-logs",
        action="store_true",
        help="print each stage's DVC output at its end",
    )
    parser.add_argument(
        "--summary",
        type=Path,
        metavar="FILE",
        help="write what became of each stage as JSON (state, outcome, seconds, log)",
    )
    args = parser.parse_args(argv)
    targets = [*args.targets, *args.dvcfile] or ["dvc.yaml"]
    cores, gpus = cpu_count(), visible_gpus()
    jobs = auto_jobs(cores, gpus) if args.jobs == "auto" else int(args.jobs)
    if jobs < 1:
        parser.error("--jobs must be >= 1")
    from dvc.exceptions import DvcException

    progress = Progress()
    try:
        nodes = read_plan(targets, check_status=not args.launch_all)
    except DvcException as exc:  # a target that names no stage, a broken dvc.yaml
        progress.close()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    todo = sum(n.launch for n in nodes)
    progress.line(
        f"{len(nodes)} stages: {todo} to launch, {len(nodes) - todo} up to date "
        f"(checked in {progress.elapsed():.1f} s); {jobs} at a time, "
        f"{max(1, cores // jobs)} thread(s) each, "
        + (f"GPUs {','.join(gpus)}" if gpus else "no GPU")
    )
    return Runner(
        nodes,
        jobs,
        cores,
        gpus,
        args.pull,
        args.show_logs,
        progress=progress,
        summary_path=args.summary,
    ).run()


if __name__ == "__main__":
    sys.exit(main())
