"""Run the benchmarks and write their figures as one table, docs/benchmarks.md.

Usage::

    python -m benchmarks.run_all                  # the scripts' own sizes (make bench)
    python -m benchmarks.run_all --quick          # the smallest sizes that still measure
    python -m benchmarks.run_all --threads 2 --out /tmp/benchmarks.md

Each script of ``BENCHES`` runs in a subprocess of its own, on ``--threads`` torch
threads (``OMP_NUM_THREADS`` and ``MKL_NUM_THREADS`` set, and the script's own
``--threads`` where it has one), with ``--json``: the JSON object it prints last
becomes rows of the table (figure, value, baseline, ratio = value / baseline, threads,
command). Every baseline is measured by the script in the same run. A script that
fails gives a row saying so, the others still run, and the exit status is 1.
``benchmarks/gpu_check.py`` (``key: value`` lines) runs only where CUDA is available;
without it its row says so. ``benchmarks/selection.py`` retrains a setting: a study of
shape selection, not a speed figure, so it is not run. The page is written atomically
(a temporary file in the same folder, then renamed over the old one).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "benchmarks.md"
NONE = "—"  # an empty cell: a figure without a baseline


@dataclass(frozen=True)
class Row:
    """One figure of the table; ``ratio`` is ``value / baseline``."""

    figure: str
    value: str
    baseline: str = NONE
    ratio: str = NONE
    threads: str = ""
    command: str = ""


@dataclass(frozen=True)
class Bench:
    """One run of a script in benchmarks/: its arguments and the reader of its output.

    ``parse`` turns the script's stdout into rows (figure, value, baseline, ratio and,
    where the script reports it, threads); ``threads_flag``: it takes ``--threads``;
    ``json_flag``: it takes ``--json``; ``cuda``: it runs only where CUDA is available.
    """

    script: str
    args: tuple[str, ...]
    quick_args: tuple[str, ...]
    parse: Callable[[str], list[Row]]
    threads_flag: bool = True
    json_flag: bool = True
    cuda: bool = False


def last_json(stdout: str) -> dict:
    """The last line of ``stdout`` that is a JSON object."""
    for line in reversed(stdout.strip().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise ValueError("no JSON line in the output")


def key_values(stdout: str) -> dict[str, str]:
    """The ``key: value`` lines of ``stdout`` (gpu_check's format), in order."""
    out = {}
    for line in stdout.splitlines():
        m = re.match(r"([\w.]+): (.*)$", line)
        if m:
            out[m.group(1)] = m.group(2).strip()
    return out


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:,.1f} ms"


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}" if b else NONE


def _threads(d: dict) -> str:
    return str(d["threads"]) if "threads" in d else ""


def parse_render(stdout: str) -> list[Row]:
    """render.py: silhouette and textured render, forward + backward, per size."""
    d, rows = last_json(stdout), []
    for r in d["sizes"]:
        base = f"ResNet-18 SGD step {_ms(r['c_res'])}"
        for kind, key in (("silhouette", "c_sil"), ("textured", "c_tex")):
            rows.append(
                Row(
                    f"soft rasterizer, {kind}, forward + backward, {r['size']} px, "
                    f"batch {d['batch']} (best-of, CPU time)",
                    _ms(r[key]),
                    base,
                    _ratio(r[key], r["c_res"]),
                    str(r["threads"]),
                )
            )
    return rows


def parse_train_step(stdout: str) -> list[Row]:
    """train_step.py: one MCMR training step per size."""
    d = last_json(stdout)
    clock = "CPU time" if d["clock"] == "cpu" else "wall time"
    return [
        Row(
            f"MCMR training step, {r['size']} px, batch {r['batch']}, level "
            f"{d['level']}, S {d['meanshapes']} (median, {clock})",
            _ms(r["mcmr_s"]),
            f"ResNet-18 SGD step {_ms(r['resnet_s'])}",
            _ratio(r["mcmr_s"], r["resnet_s"]),
            _threads(d),
        )
        for r in d["sizes"]
    ]


def parse_reconstruct(stdout: str) -> list[Row]:
    """reconstruct.py: latency against a ResNet-18 forward, and folder throughput."""
    d = last_json(stdout)
    t, clock = d["latency_s"], "CPU time" if d["clock"] == "cpu" else "wall time"
    what = f"batch 1, {d['size']} px, level {d['level']}, S {d['meanshapes']}"
    base = f"ResNet-18 forward {_ms(t['resnet'])}"
    rows = [
        Row(f"{name}, {what} (median, {clock})", _ms(s), base, _ratio(s, t["resnet"]))
        for name, s in (
            ("reconstruct forward", t["forward"]),
            ("reconstruct pipeline (decode, crop, forward, export)", d["pipeline_s"]),
            ("reconstruct pipeline without the turntable", d["no_turntable_s"]),
        )
    ]
    rates, b = d["images_per_s"], str(d["batch"])
    if b != "1":
        rows.append(
            Row(
                f"reconstruct_files, folder of {d['folder']} x {d['size']} px JPEGs, "
                f"batch {b} (files written, wall time)",
                f"{rates[b]:.2f} images/s",
                f"batch 1: {rates['1']:.2f} images/s",
                _ratio(rates[b], rates["1"]),
            )
        )
    return [replace(r, threads=_threads(d)) for r in rows]


def parse_train_memory(stdout: str) -> list[Row]:
    """train_memory.py: peak RSS of a CPU fit against a one-step fit."""
    d = last_json(stdout)
    return [
        Row(
            f"peak RSS of a CPU fit, {d['steps']} steps, batch {d['batch']}, "
            f"{d['size']} px",
            f"{d['peak_mib']:,.0f} MiB",
            f"1 step: {d['one_step_mib']:,.0f} MiB",
            _ratio(d["peak_mib"], d["one_step_mib"]),
            _threads(d),
        )
    ]


def parse_iou3d(stdout: str) -> list[Row]:
    """iou3d.py: instances per second of each voxelisation protocol."""
    d = last_json(stdout)
    return [
        Row(
            f"3D IoU, {m['method']} protocol at 32^3, {d['instances']} instances "
            "(wall time)",
            f"{d['instances'] / m['seconds']:,.1f} instances/s",
            threads=_threads(d),
        )
        for m in d["methods"]
    ]


def parse_preprocess(stdout: str) -> list[Row]:
    """preprocess.py: objects per second cropped, resized and packed, per size."""
    d = last_json(stdout)
    return [
        Row(
            f"preprocess, {r['size']} px, {r['objects']} objects (wall time)",
            f"{r['objects'] / r['seconds']:,.1f} objects/s",
            threads=_threads(d),
        )
        for r in d["sizes"]
    ]


def parse_synth_speed(stdout: str) -> list[Row]:
    """synth_speed.py: synthetic images per second, per source size."""
    d = last_json(stdout)
    return [
        Row(
            f"synthetic data, {r['height']} x {r['width']}, {r['images']} images "
            "(wall time)",
            f"{r['images'] / r['seconds']:,.1f} images/s",
            threads=_threads(d),
        )
        for r in d["runs"]
    ]


# gpu_check's lines that describe the run rather than measure something
GPU_CONTEXT = {"gpu_check", "gpu_check.total_s", "parity.setup", "synthetic_birds"}


def parse_gpu_check(stdout: str) -> list[Row]:
    """gpu_check.py: one row per measurement line (its value is the line's text)."""
    kv = key_values(stdout)
    m = re.search(r"threads (\d+)", kv.get("gpu_check", ""))
    return [
        Row(f"GPU check: {k}", v, threads=m.group(1) if m else "")
        for k, v in kv.items()
        if k not in GPU_CONTEXT
    ]


BENCHES = (
    Bench("render.py", (), ("--sizes", "64", "--repeats", "3"), parse_render),
    Bench(
        "train_step.py",
        ("--clock", "cpu"),
        ("--sizes", "64", "--clock", "cpu"),
        parse_train_step,
    ),
    Bench(
        "train_step.py",
        ("--sizes", "64", "--level", "4", "--meanshapes", "14", "--clock", "cpu"),
        ("--sizes", "64", "--level", "4", "--meanshapes", "14", "--clock", "cpu"),
        parse_train_step,
    ),
    Bench(
        "reconstruct.py",
        ("--clock", "cpu"),
        ("--clock", "cpu", "--repeats", "3", "--folder", "4", "--batch", "4"),
        parse_reconstruct,
    ),
    Bench("train_memory.py", (), ("--steps", "10"), parse_train_memory),
    Bench(
        "iou3d.py",
        (),
        ("--instances", "50", "--gt", "5"),
        parse_iou3d,
        threads_flag=False,
    ),
    Bench(
        "preprocess.py",
        (),
        ("--per-subtype", "1"),
        parse_preprocess,
        threads_flag=False,
    ),
    Bench(
        "synth_speed.py",
        (),
        ("--per-subtype", "1"),
        parse_synth_speed,
        threads_flag=False,
    ),
    Bench(
        "gpu_check.py",
        (),
        ("--skip", "paper,ddp"),
        parse_gpu_check,
        json_flag=False,
        cuda=True,
    ),
)
# Scripts in benchmarks/ that are not run, and why (the page says so).
LEFT_OUT = {
    "selection.py": "a study, not a speed figure: it retrains a setting and reports "
    "its shape-selection accuracy (run it alone, after `make repro`)",
    "noop_repro.py": "it times DVC on a workspace where the graph has run: run it "
    "there, after `make repro` (docs/performance.md)",
}


def command(bench: Bench, threads: int, quick: bool) -> list[str]:
    """The script's argument list (after ``python``)."""
    cmd = [f"benchmarks/{bench.script}", *(bench.quick_args if quick else bench.args)]
    if bench.threads_flag:
        cmd += ["--threads", str(threads)]
    if bench.json_flag:
        cmd.append("--json")
    return cmd


def _subprocess(argv: list[str], env: dict[str, str]) -> tuple[int, str, str]:
    p = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    return p.returncode, p.stdout, p.stderr


def collect(
    benches=BENCHES,
    *,
    threads: int = 1,
    quick: bool = False,
    cuda: bool = False,
    run: Callable[[list[str], dict[str, str]], tuple[int, str, str]] = _subprocess,
    log: Callable[[str], None] = lambda line: None,
) -> tuple[list[Row], bool]:
    """Run every bench (``run(argv, env) -> (returncode, stdout, stderr)``).

    Returns:
        rows: the table, in the order of ``benches``; a bench that failed, printed
            nothing readable or needs CUDA where there is none gives one row saying so.
        ok: whether every bench that ran gave its figures.
    """
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p
    )
    rows, ok = [], True
    for i, bench in enumerate(benches, 1):
        args = command(bench, threads, quick)
        shown = f"OMP_NUM_THREADS={threads} python {shlex.join(args)}"
        if bench.cuda and not cuda:
            rows.append(Row(bench.script, "not run: no GPU", command=shown))
            log(f"[{i}/{len(benches)}] {bench.script}: not run, no GPU")
            continue
        t0 = time.perf_counter()
        rc, stdout, stderr = run([sys.executable, *args], env)
        log(f"[{i}/{len(benches)}] {shown}: {time.perf_counter() - t0:.0f} s")
        try:
            if rc != 0:
                last = (stderr.strip().splitlines() or ["no message"])[-1]
                raise RuntimeError(f"failed (exit {rc}): {last[:200]}")
            got = bench.parse(stdout)
            if not got:
                raise ValueError("printed no figure")
        except Exception as e:  # one bench's failure is its row, not the run's end
            ok = False
            rows.append(Row(bench.script, f"{e}", command=shown))
            continue
        rows += [
            replace(r, threads=r.threads or str(threads), command=shown) for r in got
        ]
    return rows, ok


def parse_lscpu(text: str) -> dict[str, str]:
    """``lscpu``'s ``Field: value`` lines as a dict (the first of each field)."""
    fields = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    return fields


def machine() -> dict[str, str]:
    """This machine: the CPU as ``lscpu`` names it, the torch version and the GPU."""
    import torch

    try:
        lscpu = subprocess.run(
            ["lscpu"], capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        lscpu = ""
    f = parse_lscpu(lscpu)
    cuda = torch.cuda.is_available()
    return {
        "cpu": f.get("Model name") or platform.processor() or "unknown",
        "cpus": f.get("CPU(s)") or str(os.cpu_count()),
        "topology": _topology(f),
        "torch": torch.__version__,
        "gpu": torch.cuda.get_device_name(0) if cuda else "",
    }


def _topology(f: dict[str, str]) -> str:
    """``S socket(s) x C cores, T thread(s) per core`` from lscpu's fields."""
    try:
        sockets, per = int(f["Socket(s)"]), int(f["Core(s) per socket"])
    except (KeyError, ValueError):
        return ""
    tpc = f.get("Thread(s) per core", "1")
    return f"{sockets} socket(s) x {per} cores, {tpc} thread(s) per core"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_page(
    rows: list[Row], mach: dict[str, str], *, threads: int, quick: bool, seconds: float
) -> str:
    """The Markdown page: what the table is, how to regenerate it, the machine, rows."""
    sizes = (
        "the smallest sizes that still measure (`make bench BENCH_ARGS=--quick`)"
        if quick
        else "the scripts' own sizes"
    )
    topology = f" ({mach['topology']})" if mach.get("topology") else ""
    lines = [
        "# Benchmarks: the figures of this machine",
        "",
        "Generated by `make bench` (`python -m benchmarks.run_all`, which runs each",
        "script of `benchmarks/` in a subprocess and reads the figures it prints); run it",
        "again to regenerate this page rather than editing it. Each baseline is measured",
        "by the same script in the same run, and ratio = value / baseline. Times are",
        "process CPU time where the script offers it (on one thread, the work done, which",
        "other load on the machine does not inflate), else wall time. What the figures",
        "mean and what the commands cost: [performance.md](performance.md).",
        "",
        f"- CPU (`lscpu` model name): {mach['cpu']}, {mach['cpus']} CPUs{topology}",
        f"- threads used: {threads} (`OMP_NUM_THREADS`, and `--threads` where the "
        "script has it)",
        f"- torch {mach['torch']}; GPU: {mach.get('gpu') or 'none'}",
        f"- sizes: {sizes}; the whole run took {seconds / 60:.1f} min",
        "",
        "| figure | value | baseline | ratio | threads | command |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [r.figure, r.value, r.baseline, r.ratio, r.threads]
        lines.append(
            "| " + " | ".join(_cell(c) for c in cells) + f" | `{_cell(r.command)}` |"
        )
    lines += ["", "Not run:", ""]
    lines += [
        f"- [`benchmarks/{script}`](../benchmarks/{script}): {why}."
        for script, why in LEFT_OUT.items()
    ]
    return "\n".join(lines) + "\n"


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file renamed over it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the smallest sizes")
    ap.add_argument("--threads", type=int, default=1, help="torch threads a benchmark")
    ap.add_argument("--out", type=Path, default=OUT, help="the page to write")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    mach = machine()
    rows, ok = collect(
        threads=args.threads,
        quick=args.quick,
        cuda=bool(mach["gpu"]),
        log=lambda line: print(line, file=sys.stderr, flush=True),
    )
    page = render_page(
        rows,
        mach,
        threads=args.threads,
        quick=args.quick,
        seconds=time.perf_counter() - t0,
    )
    write_atomic(args.out, page)
    print(f"wrote {args.out} ({len(rows)} rows)", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
