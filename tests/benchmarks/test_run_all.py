"""benchmarks/run_all.py: it reads each script's output and writes one table.

No benchmark runs here: ``collect`` is given a fake runner that returns the outputs the
scripts print (their human lines, then the ``--json`` line or gpu_check's
``key: value`` lines).
"""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from tests.test_docs import history_problems, link_problems

ROOT = Path(__file__).resolve().parents[2]


def _load():
    spec = importlib.util.spec_from_file_location(
        "bench_run_all", ROOT / "benchmarks" / "run_all.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


ra = _load()


def _out(human: str, result: dict) -> str:
    return f"{human}\n{json.dumps(result)}\n"


RENDER = _out(
    "device=cpu batch=16 threads=1\n  64 ... table ...",
    {
        "device": "cpu",
        "batch": 16,
        "sizes": [
            dict(size=64, pairs=1, coverage=0.4, t_sil=0.2, t_tex=0.3, t_res=1.0,
                 c_sil=0.1, c_tex=0.15, c_res=0.5, peak_mb=12.0, threads=1),
        ],
    },
)  # fmt: skip
TRAIN_STEP = _out(
    "torch 2, device cpu\n  64 px: MCMR step ... ratio 2.90 (goal <= 3)",
    {
        "device": "cpu",
        "threads": 1,
        "level": 4,
        "meanshapes": 14,
        "clock": "cpu",
        "sizes": [
            dict(size=64, batch=16, mcmr_s=1.5, resnet_s=0.5, ratio=3.0,
                 mcmr_img_s=10.7, resnet_img_s=32, peak_mib=900.0,
                 peak_kind="process peak RSS", percept=False, parts_ms={}),
        ],
    },
)  # fmt: skip
RECONSTRUCT = _out(
    "threads=1 ...\nratios to ResNet-18 forward (goal <= 2.0):",
    {
        "threads": 1,
        "size": 256,
        "meanshapes": 4,
        "level": 4,
        "clock": "cpu",
        "latency_s": dict(decode=0.002, crop=0.003, forward=0.2, export=0.3,
                          export_no_tt=0.1, resnet=0.1, encoder=0.09, texture=0.05,
                          deform=0.04, turntable=0.2),
        "pipeline_s": 0.505,
        "no_turntable_s": 0.305,
        "folder": 4,
        "batch": 4,
        "images_per_s": {"1": 2.0, "4": 3.0},
        "forward_images_per_s": 6.0,
    },
)  # fmt: skip
TRAIN_MEMORY = _out(
    "peak RSS: 1 step 1000 MiB | 10 steps 1100 MiB | extra +100 MiB | ratio 1.100",
    dict(threads=1, batch=16, size=64, steps=10, peak_mib=1100.0, one_step_mib=1000.0),
)
IOU3D = _out(
    "surface_fill: 50 instances in 2.00 s",
    dict(
        threads=1,
        instances=50,
        methods=[
            dict(method="surface_fill", seconds=2.0, mean_iou=0.5),
            dict(method="solid", seconds=0.5, mean_iou=0.6),
        ],
    ),
)
PREPROCESS = _out(
    "preprocess   64 px: 80 objects in 4.00 s = 20.0 objects/s",
    dict(threads=1, sizes=[dict(size=64, objects=80, seconds=4.0)]),
)
SYNTH = _out(
    "48x64: 93 images in 3.1 s = 30.0 img/s",
    dict(threads=1, runs=[dict(height=48, width=64, images=93, seconds=3.1)]),
)
GPU_CHECK = (
    "gpu_check: torch 2, device cuda (H100), 1 CUDA devices, threads 1, full sizes\n"
    "parity.setup: cuda float32 vs cpu float32 / cpu float64; ...\n"
    "parity.rgb_max_abs: 1.2e-06 vs cpu fp32, 1.3e-06 vs cpu fp64 (max |ref| 1.0)\n"
    "train_step.fp32.level3: 80.0 ms/step, 200.0 images/s, peak 2.0 GiB; val ...\n"
    "gpu_check.total_s: 61.0\n"
)

PARSED = {
    "render": (ra.parse_render, RENDER, 2),
    "train_step": (ra.parse_train_step, TRAIN_STEP, 1),
    "reconstruct": (ra.parse_reconstruct, RECONSTRUCT, 4),
    "train_memory": (ra.parse_train_memory, TRAIN_MEMORY, 1),
    "iou3d": (ra.parse_iou3d, IOU3D, 2),
    "preprocess": (ra.parse_preprocess, PREPROCESS, 1),
    "synth_speed": (ra.parse_synth_speed, SYNTH, 1),
    "gpu_check": (ra.parse_gpu_check, GPU_CHECK, 2),
}


@pytest.mark.parametrize("name", sorted(PARSED))
def test_each_output_gives_its_rows(name):
    parse, stdout, count = PARSED[name]
    rows = parse(stdout)
    assert len(rows) == count, rows
    for r in rows:
        assert r.figure and r.value and r.threads == "1", r


def test_the_ratios_are_value_over_baseline():
    sil, tex = ra.parse_render(RENDER)
    assert (sil.value, sil.baseline, sil.ratio) == (
        "100.0 ms",
        "ResNet-18 SGD step 500.0 ms",
        "0.20",
    )
    assert "textured" in tex.figure and "64 px" in tex.figure and tex.ratio == "0.30"
    (step,) = ra.parse_train_step(TRAIN_STEP)
    assert "level 4, S 14" in step.figure and "CPU time" in step.figure
    assert (step.value, step.ratio) == ("1,500.0 ms", "3.00")
    fwd, full, no_tt, files = ra.parse_reconstruct(RECONSTRUCT)
    assert (fwd.ratio, full.ratio, no_tt.ratio) == ("2.00", "5.05", "3.05")
    assert fwd.baseline == "ResNet-18 forward 100.0 ms"
    assert (files.value, files.baseline, files.ratio) == (
        "3.00 images/s",
        "batch 1: 2.00 images/s",
        "1.50",
    )
    (mem,) = ra.parse_train_memory(TRAIN_MEMORY)
    assert (mem.value, mem.baseline, mem.ratio) == (
        "1,100 MiB",
        "1 step: 1,000 MiB",
        "1.10",
    )
    surface, solid = ra.parse_iou3d(IOU3D)
    assert (surface.value, solid.value) == ("25.0 instances/s", "100.0 instances/s")
    assert surface.baseline == surface.ratio == ra.NONE


def test_gpu_check_rows_are_its_measurement_lines():
    parity, step = ra.parse_gpu_check(GPU_CHECK)
    assert parity.figure == "GPU check: parity.rgb_max_abs"
    assert parity.value.startswith("1.2e-06 vs cpu fp32")
    assert step.figure == "GPU check: train_step.fp32.level3"


def test_last_json_takes_the_last_object_line():
    assert ra.last_json('{"a": 1}\ntext\n{"a": 2}\nmore text\n') == {"a": 2}
    with pytest.raises(ValueError, match="no JSON line"):
        ra.last_json("a table\nwithout json\n")


OUTPUTS = {
    "render.py": RENDER,
    "train_step.py": TRAIN_STEP,
    "reconstruct.py": RECONSTRUCT,
    "train_memory.py": TRAIN_MEMORY,
    "iou3d.py": IOU3D,
    "preprocess.py": PREPROCESS,
    "synth_speed.py": SYNTH,
    "gpu_check.py": GPU_CHECK,
}


def _fake_run(calls, fail=()):
    def run(argv, env):
        calls.append((argv, env))
        script = Path(argv[1]).name
        if script in fail:
            return 1, "", "Traceback ...\nRuntimeError: out of memory\n"
        return 0, OUTPUTS[script], ""

    return run


def test_collect_runs_each_script_on_the_threads_given():
    calls = []
    rows, ok = ra.collect(threads=2, quick=True, cuda=True, run=_fake_run(calls))
    assert ok and len(calls) == len(ra.BENCHES)
    for (argv, env), bench in zip(calls, ra.BENCHES):
        assert argv[0] == sys.executable
        assert argv[1:] == ra.command(bench, 2, quick=True)
        assert env["OMP_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "2"
        assert ("--threads" in argv) == bench.threads_flag
        assert ("--json" in argv) == bench.json_flag
    render = next(r for r in rows if "soft rasterizer" in r.figure)
    assert render.command == (
        "OMP_NUM_THREADS=2 python benchmarks/render.py --sizes 64 --repeats 3 "
        "--threads 2 --json"
    )
    iou = next(r for r in rows if r.figure.startswith("3D IoU"))
    assert "--threads" not in iou.command and iou.command.endswith("--gt 5 --json")
    assert any(r.figure.startswith("GPU check") for r in rows)


def test_without_cuda_gpu_check_is_a_row_not_a_run():
    calls = []
    rows, ok = ra.collect(threads=1, cuda=False, run=_fake_run(calls))
    assert ok
    assert all("gpu_check" not in argv[1] for argv, _ in calls)
    (gpu,) = [r for r in rows if "gpu_check" in r.command]
    assert (gpu.figure, gpu.value) == ("gpu_check.py", "not run: no GPU")


def test_a_failing_script_is_its_row_and_the_rest_still_run():
    calls = []
    run = _fake_run(calls, fail={"train_memory.py"})
    rows, ok = ra.collect(threads=1, run=run)
    assert not ok
    assert len(calls) == len(ra.BENCHES) - 1  # all but the GPU check
    (bad,) = [r for r in rows if r.figure == "train_memory.py"]
    assert bad.value == "failed (exit 1): RuntimeError: out of memory"
    assert any(r.figure.startswith("synthetic data") for r in rows)


def test_an_unreadable_output_is_its_row():
    def run(argv, env):
        return 0, "a table but no json\n", ""

    bench = ra.BENCHES[0]
    rows, ok = ra.collect([bench], run=run)
    assert not ok and rows[0].value == "no JSON line in the output"


LSCPU = """Architecture:                            x86_64
CPU(s):                                  2
Model name:                              AMD EPYC
Thread(s) per core:                      1
Core(s) per socket:                      2
Socket(s):                               1
Flags:                                   fpu de pse
"""


def test_lscpu_fields():
    f = ra.parse_lscpu(LSCPU)
    assert (f["Model name"], f["CPU(s)"]) == ("AMD EPYC", "2")
    assert ra._topology(f) == "1 socket(s) x 2 cores, 1 thread(s) per core"
    assert ra._topology({}) == ""


MACHINE = {
    "cpu": "AMD EPYC",
    "cpus": "2",
    "topology": "1 socket(s) x 2 cores, 1 thread(s) per core",
    "torch": "2.14.1+cu130",
    "gpu": "",
}


def _page(rows, quick=False):
    return ra.render_page(rows, MACHINE, threads=1, quick=quick, seconds=300)


def test_the_page_has_one_row_per_figure_and_names_the_machine():
    rows, _ = ra.collect(threads=1, run=_fake_run([]))
    text = _page(rows)
    assert "make bench" in text
    assert "AMD EPYC, 2 CPUs (1 socket(s) x 2 cores, 1 thread(s) per core)" in text
    assert "torch 2.14.1+cu130; GPU: none" in text and "5.0 min" in text
    table = [line for line in text.splitlines() if line.startswith("| ")]
    assert table[0] == "| figure | value | baseline | ratio | threads | command |"
    assert len(table) == 1 + len(rows)
    assert all(line.count(" | ") == 5 for line in table)  # "|" in a value is escaped
    assert "max \\|ref\\|" in _page(ra.parse_gpu_check(GPU_CHECK))
    assert "selection.py" in text and "a study, not a speed figure" in text


def test_the_page_passes_the_docs_checks():
    rows, _ = ra.collect(threads=1, cuda=True, run=_fake_run([]))
    for quick in (False, True):
        text = _page(rows, quick)
        assert not history_problems(text), history_problems(text)
        assert not link_problems(ROOT / "docs" / "benchmarks.md", text)


def test_the_page_is_written_atomically(tmp_path):
    out = tmp_path / "docs" / "benchmarks.md"
    ra.write_atomic(out, "old\n")
    ra.write_atomic(out, "new\n")
    assert out.read_text() == "new\n"
    assert [p.name for p in out.parent.iterdir()] == ["benchmarks.md"]
    assert out.stat().st_mode & 0o777 == 0o644


def test_every_benchmark_script_is_run_or_left_out_with_a_reason():
    scripts = {p.name for p in (ROOT / "benchmarks").glob("*.py")} - {"run_all.py"}
    assert scripts == {b.script for b in ra.BENCHES} | set(ra.LEFT_OUT)
