"""Stage `report`: reports/index.html, the page a person opens. Usage: python -m stages.report

The tables (rebuilt from reports/metrics, as the `tables` stage builds them), the
training curves of reports/plots (each train stage's log), the PNGs of
reports/figures and the mask sets' sample sheets of reports/samples, and per setting
the meshes of its first qualitative test images (the crops in
reports/eval/<setting>/figures.npz) reconstructed by the setting's
checkpoint and exported by :func:`pipeline.reconstruct.export` (its ``mesh.glb``),
embedded in the page. The 3D viewer script is not an output: ``make viewer``.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

from pipeline.checkpoint import load_model
from pipeline.reconstruct import Reconstruction, export, reconstruct_batch
from pipeline.reports import MeshView, png_bytes, write_report_page
from pipeline.settings import base_settings, read_alias
from pipeline.tables import build_tables, summarize_claims
from stages.common import MODELS, REPORTS, params_or_exit

PAGE = REPORTS / "index.html"
PLOTS = REPORTS / "plots"  # reports/plots/<setting>.json: the train stages' plots
MESHES_PER_SETTING = 3  # the first qualitative test images (eval.qualitative_count)
TEXTURE_MAX = 128  # texture side cap of an embedded mesh (paper profile: 256)


def setting_meshes(
    checkpoint: Path, crops: np.ndarray, count: int = MESHES_PER_SETTING
) -> list[MeshView]:
    """Reconstruct the first ``count`` crops and export each as :func:`export` does.

    Args:
        checkpoint: the setting's ``checkpoint.pt``.
        crops: (N, 3, R, R) float in [0, 1], the evaluation's qualitative inputs.
        count: how many to reconstruct.

    Returns:
        One :class:`MeshView` per crop, in order.
    """
    model, _ = load_model(checkpoint, "cpu")
    x = torch.from_numpy(np.ascontiguousarray(crops[:count])).float()
    side = float(x.shape[-1])
    recs = reconstruct_batch(model, x, [(0.0, 0.0, side, side)] * x.shape[0])
    return [
        MeshView(_glb(_small_texture(r)), png_bytes(c), f"test image {i}")
        for i, (r, c) in enumerate(zip(recs, crops[:count]))
    ]


def _small_texture(rec: Reconstruction) -> Reconstruction:
    """The texture resampled to at most TEXTURE_MAX a side (corners kept, so u = +-1
    stay on the seam meridian), to keep the committed page small."""
    h, w = rec.texture.shape[1:]
    if max(h, w) <= TEXTURE_MAX:
        return rec
    size = (max(2, h * TEXTURE_MAX // max(h, w)), max(2, w * TEXTURE_MAX // max(h, w)))
    tex = torch.nn.functional.interpolate(
        rec.texture[None], size=size, mode="bilinear", align_corners=True
    )[0]
    return dataclasses.replace(rec, texture=tex)


def _glb(rec: Reconstruction) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        return (
            export(rec, Path(d) / "mesh", turntable_size=0) / "mesh.glb"
        ).read_bytes()


def main() -> None:
    params = params_or_exit()
    metrics = {}
    for name in params.settings:
        path = REPORTS / "metrics" / f"{name}.json"
        if path.exists():
            metrics[name] = json.loads(path.read_text())
    meshes, notes = {}, {}
    for name in base_settings(params):  # seed replicas: in the tables only
        alias = read_alias(MODELS / name)
        npz = REPORTS / "eval" / name / "figures.npz"
        if alias is not None:
            notes[name] = alias["reason"]
        elif not npz.exists():
            notes[name] = "not evaluated"
        else:
            with np.load(npz) as z:
                crops = z["q_input"] if "q_input" in z.files else None
            if crops is None or len(crops) == 0:
                notes[name] = "no test images"
            else:
                meshes[name] = setting_meshes(MODELS / name / "checkpoint.pt", crops)
    curves = {
        name: json.loads((PLOTS / f"{name}.json").read_text())
        for name in base_settings(params)
        if (PLOTS / f"{name}.json").exists()
    }
    figures = sorted(p.name for p in (REPORTS / "figures").glob("*.png"))
    samples = sorted(p.name for p in (REPORTS / "samples").glob("*.png"))
    perf_path = REPORTS / "perf.json"  # the perf stage's measurement
    perf = json.loads(perf_path.read_text()) if perf_path.exists() else None
    write_report_page(
        PAGE,
        build_tables(metrics, params, perf),
        summarize_claims(metrics),
        params,
        figures,
        meshes,
        notes,
        curves,
        samples,
    )
    kb = PAGE.stat().st_size / 1024
    print(
        f"wrote {PAGE} ({kb:.0f} KB, meshes of {len(meshes)} settings, "
        f"curves of {sum(1 for c in curves.values() if c)})"
    )


if __name__ == "__main__":
    main()
