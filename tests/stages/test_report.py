"""Stage `report`: the embedded meshes are the reconstruct export's, and the page is
written from a workspace with one evaluated setting, one alias and the rest missing,
with the training curves of the settings that have a log in reports/plots."""

import dataclasses
import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline.checkpoint import save_checkpoint
from pipeline.model import MCMR
from pipeline.reconstruct import export, reconstruct_batch
from stages import report

trimesh = pytest.importorskip("trimesh")
ROOT = Path(__file__).resolve().parents[2]
SIZE = 64


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "checkpoint.pt"
    save_checkpoint(path, MCMR(num_meanshapes=2, image_size=SIZE), epoch=1, step=1)
    return path


def _crops(n: int) -> np.ndarray:
    return np.random.default_rng(0).random((n, 3, SIZE, SIZE), dtype=np.float32)


def test_setting_meshes_are_the_glb_files_reconstruct_writes(ckpt, tmp_path):
    crops = _crops(4)
    views = report.setting_meshes(ckpt, crops, count=2)
    assert [v.label for v in views] == ["test image 0", "test image 1"]
    model, _ = report.load_model(ckpt, "cpu")
    boxes = [(0, 0, SIZE, SIZE)] * 2
    rec = reconstruct_batch(model, torch.from_numpy(crops[:2]), boxes)[1]  # same batch
    glb = (export(rec, tmp_path / "r", turntable_size=0) / "mesh.glb").read_bytes()
    assert views[1].glb == glb  # byte for byte, at a texture within TEXTURE_MAX
    mesh = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh", process=False)
    assert len(mesh.vertices) == rec.num_export_verts and len(mesh.faces) == len(
        rec.faces
    )
    assert Image.open(io.BytesIO(views[0].thumbnail)).size == (SIZE, SIZE)


def test_a_large_texture_is_shrunk_with_its_seam_columns_kept(ckpt):
    model, _ = report.load_model(ckpt, "cpu")
    rec = reconstruct_batch(model, torch.from_numpy(_crops(1)), [(0, 0, SIZE, SIZE)])[0]
    assert report._small_texture(rec) is rec  # 64 px: untouched
    big = dataclasses.replace(rec, texture=torch.rand(3, 256, 256))
    small = report._small_texture(big).texture
    assert small.shape == (3, report.TEXTURE_MAX, report.TEXTURE_MAX)
    for col in (0, -1):  # u = -1 and u = +1: the seam meridian, kept exactly
        assert torch.allclose(small[:, 0, col], big.texture[:, 0, col], atol=1e-6)


def test_main_writes_the_page_with_meshes_notes_and_tables(ckpt, tmp_path, monkeypatch):
    shutil.copyfile(ROOT / "params.yaml", tmp_path / "params.yaml")
    names = list(report.params_or_exit(tmp_path / "params.yaml").settings)
    done, alias = names[0], names[1]
    (tmp_path / "models" / done).mkdir(parents=True)
    shutil.copyfile(ckpt, tmp_path / "models" / done / "checkpoint.pt")
    (tmp_path / "models" / alias).mkdir(parents=True)
    (tmp_path / "models" / alias / "alias.json").write_text(
        json.dumps({"alias_of": done, "reason": f"repeats {done}"})
    )
    (tmp_path / "reports" / "eval" / done).mkdir(parents=True)
    np.savez_compressed(
        tmp_path / "reports" / "eval" / done / "figures.npz", q_input=_crops(5)
    )
    (tmp_path / "reports" / "figures").mkdir()
    (tmp_path / "reports" / "samples").mkdir()
    Image.new("RGB", (4, 4)).save(
        tmp_path / "reports" / "samples" / "p3d-pointrend.png"
    )
    (tmp_path / "reports" / "plots").mkdir()
    log = [
        {"epoch": e, "train/total": 9.0 / e, "val/mask_iou": 0.1 * e} for e in (1, 2)
    ]
    (tmp_path / "reports" / "plots" / f"{done}.json").write_text(json.dumps(log))
    (tmp_path / "reports" / "plots" / f"{alias}.json").write_text("[]")
    monkeypatch.chdir(tmp_path)
    report.main()
    page = (tmp_path / "reports" / "index.html").read_text()
    assert f'data-setting="{done}"' in page  # its curves, in each table showing it
    assert f"{alias}</a> (no curves: repeats {done})" in page
    section = page[page.index(f'id="s-{done}"') :]
    section = section[: section.index("</article>")]
    assert section.count("data:model/gltf-binary;base64,") == report.MESHES_PER_SETTING
    assert f"No meshes: repeats {done}." in page
    assert "No meshes: not evaluated." in page
    assert 'src="samples/p3d-pointrend.png"' in page and "table2" in page
    assert os.path.getsize("reports/index.html") < 1_000_000
