"""Reconstruct from user images: exported files, seam-safe UVs, pose, bad inputs, batching.

A tiny untrained checkpoint (MCMR at 64 px, two meanshapes, perturbed BatchNorm
statistics so that eval mode matters) is written once per module with
``save_checkpoint``, as training writes it, and read back with ``weights_only=True``.
The CLI runs in-process through ``pipeline.__main__.main`` (the same return code
``python -m pipeline`` exits with).
"""

import json
import math
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline import reconstruct as R
from pipeline.__main__ import main
from pipeline.checkpoint import FORMAT_VERSION, load_model, save_checkpoint
from pipeline.data import images
from pipeline.data.boxes import square_box
from pipeline.geometry import project, sphere_uv
from pipeline.model import MCMR
from pipeline.render import sample_texture

trimesh = pytest.importorskip("trimesh")

SIZE = 64


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    model = MCMR(num_meanshapes=2, image_size=SIZE)
    g = torch.Generator().manual_seed(1)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d | torch.nn.BatchNorm1d):
            m.running_mean.normal_(0, 0.1, generator=g)
            m.running_var.uniform_(0.8, 1.5, generator=g)
    path = tmp_path_factory.mktemp("ckpt") / "checkpoint.pt"
    save_checkpoint(
        path, model, epoch=1, step=2, params={"profile": "test", "image_size": SIZE}
    )
    return path


@pytest.fixture(scope="module")
def model(ckpt) -> MCMR:
    blob = torch.load(ckpt, weights_only=True)  # the file alone rebuilds the model
    assert (
        blob["format_version"] == FORMAT_VERSION
        and blob["params"]["image_size"] == SIZE
    )
    return load_model(ckpt)[0]


def _photo(path: Path, w: int = 90, h: int = 70, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    a = np.stack([xx / w, yy / h, 0.5 + 0.5 * np.sin(xx / 5.0 + seed)], -1)
    a = (a * 200 + rng.integers(0, 55, (h, w, 3))).clip(0, 255).astype(np.uint8)
    Image.fromarray(a).save(path)
    return path


def _png_header(path: Path, w: int, h: int) -> Path:
    """A PNG that claims w x h pixels (a header, no real data): a cheap 'very large image'."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 64)  # a few bytes of (far too little) pixel data
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat))
    return path


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main(["reconstruct", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def _glb(path: Path):
    """(json, binary chunk) of a .glb file."""
    b = path.read_bytes()
    n = struct.unpack_from("<I", b, 12)[0]
    js = json.loads(b[20 : 20 + n])
    m = struct.unpack_from("<I", b, 20 + n)[0]
    return js, b[28 + n : 28 + n + m]


def _accessor(js, blob, index) -> np.ndarray:
    a = js["accessors"][index]
    view = js["bufferViews"][a["bufferView"]]
    assert "byteStride" not in view
    dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16}[a["componentType"]]
    k = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}[a["type"]]
    start = view.get("byteOffset", 0) + a.get("byteOffset", 0)
    return np.frombuffer(blob, dtype, a["count"] * k, start).reshape(a["count"], k)


# ----------------------------------------------------------------------------- export


@pytest.fixture(scope="module")
def exported(model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("export")
    img = _photo(tmp / "photo.png")
    bbox = (12.0, 9.0, 61.0, 50.0)
    rec = R.reconstruct(model, img, bbox=bbox)
    return rec, R.export(rec, tmp / "out"), bbox, img


def test_glb_loads_with_counts_and_texture(exported):
    rec, out, _, _ = exported
    v2, f2, uv = R.export_uv(
        rec.verts, rec.faces, rec.sphere_verts, tuple(rec.texture.shape[1:])
    )
    n_verts, n_faces = rec.verts.shape[0], rec.faces.shape[0]
    assert v2.shape[0] == rec.num_export_verts > n_verts  # seam / pole duplicates
    assert set(f2.unique().tolist()) == set(range(v2.shape[0]))  # nothing unreferenced
    assert torch.equal(v2[:n_verts], rec.verts)
    mesh = trimesh.load(out / "mesh.glb", force="mesh", process=False)
    assert mesh.vertices.shape == (v2.shape[0], 3) and mesh.faces.shape == (n_faces, 3)
    mat = mesh.visual.material
    image = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
    assert image is not None and image.size == (
        rec.texture.shape[2] - 1,
        rec.texture.shape[1],
    )
    # baseColorFactor multiplies the texture: it must be white, not trimesh's 0.4 grey
    js, blob = _glb(out / "mesh.glb")
    factor = js["materials"][0]["pbrMetallicRoughness"].get(
        "baseColorFactor", [1, 1, 1, 1]
    )
    assert factor == [1.0, 1.0, 1.0, 1.0]
    # glTF: y up (180 deg about x from the model frame), texcoords top-down (1 - v)
    prim = js["meshes"][0]["primitives"][0]
    pos = _accessor(js, blob, prim["attributes"]["POSITION"])
    tex = _accessor(js, blob, prim["attributes"]["TEXCOORD_0"])
    np.testing.assert_allclose(
        pos, (v2 * torch.tensor([1.0, -1.0, -1.0])).numpy(), atol=1e-6
    )
    np.testing.assert_allclose(tex[:, 0], uv[:, 0].numpy(), atol=1e-6)
    np.testing.assert_allclose(tex[:, 1], 1 - uv[:, 1].numpy(), atol=1e-6)
    assert js.get("samplers") is None or all(
        s.get("wrapS", 10497) == 10497 for s in js["samplers"]
    )  # REPEAT, which the seam faces (u > 1) rely on


def test_obj_mtl_texture(exported):
    rec, out, _, _ = exported
    mtl = (out / "mesh.mtl").read_text()
    obj = (out / "mesh.obj").read_text()
    assert "mtllib mesh.mtl" in obj
    maps = [
        line.split(None, 1)[1].strip()
        for line in mtl.splitlines()
        if line.startswith("map_Kd")
    ]
    assert maps == ["texture.png"] and (out / maps[0]).is_file()
    mesh = trimesh.load(out / "mesh.obj", force="mesh", process=False)
    assert mesh.faces.shape == tuple(rec.faces.shape)
    assert mesh.vertices.shape[0] == rec.num_export_verts
    assert mesh.visual.material.image is not None
    # vt is OBJ's v-up: the same numbers as export_uv, the face indices v/vt paired
    _, f2, uv = R.export_uv(
        rec.verts, rec.faces, rec.sphere_verts, tuple(rec.texture.shape[1:])
    )
    vt = np.array(
        [
            [float(x) for x in ln.split()[1:]]
            for ln in obj.splitlines()
            if ln.startswith("vt ")
        ]
    )
    np.testing.assert_allclose(vt, uv.numpy(), atol=1e-6)
    f = [
        [c.split("/") for c in ln.split()[1:]]
        for ln in obj.splitlines()
        if ln.startswith("f ")
    ]
    assert all(a == b for face in f for a, b in face)  # v/vt paired
    np.testing.assert_array_equal(
        np.array([[int(a) for a, _ in face] for face in f]) - 1, f2.numpy()
    )
    assert (out / "meanshape_weights.json").is_file()


def _bilinear_wrap(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample an (H, W, 3) image at OBJ-convention uv, repeating in u, clamped in v."""
    h, w = img.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = np.clip((1 - uv[:, 1]) * h - 0.5, 0, h - 1)
    x0, y0 = np.floor(x).astype(int), np.clip(np.floor(y).astype(int), 0, h - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    xa, xb = x0 % w, (x0 + 1) % w
    top = img[y0, xa] * (1 - fx) + img[y0, xb] * fx
    bot = img[y0 + 1, xa] * (1 - fx) + img[y0 + 1, xb] * fx
    return top * (1 - fy) + bot * fy


def test_export_uv_seam_safe(model):
    """Colours at face centroids through the exported UVs match the renderer's lookup."""
    ht, wt = 8, 48  # few rows: a half-texel slip in v shows
    u = torch.linspace(-1, 1, wt)[None].expand(ht, wt)
    v = torch.linspace(-1, 1, ht)[:, None].expand(ht, wt)
    # smooth and periodic in u (column 0 = column Wt - 1, the same meridian)
    texture = torch.stack(
        [
            0.5 + 0.4 * torch.cos(math.pi * u),
            0.5 + 0.4 * torch.sin(math.pi * u),
            0.05 + 0.45 * (v + 1),
        ]
    )  # (3, Ht, Wt)
    sphere, faces = model.sphere_verts, model.faces
    _, f2, uv = R.export_uv(sphere, faces, sphere, (ht, wt))
    img = np.asarray(R.export_texture(texture), dtype=np.float64) / 255.0
    got = _bilinear_wrap(img, uv[f2].mean(1).double().numpy())  # (F, 3)
    centroid = sphere[faces].mean(1)  # (F, 3)
    want = sample_texture(
        texture[None], torch.zeros(len(faces), dtype=torch.long), sphere_uv(centroid)
    )
    err = np.abs(got - want.double().numpy()).max(1)
    su = sphere_uv(sphere)[:, 0]
    seam = (su[faces].max(1).values - su[faces].min(1).values) > 1
    pole = (sphere[faces][..., :2].norm(dim=-1) < 1e-6).any(1)
    assert seam.sum() >= 5 and pole.sum() >= 5
    assert err.max() < 0.03, (
        err.max(),
        err[seam.numpy()].max(),
        err[pole.numpy()].max(),
    )
    # the naive per-vertex UVs smear the seam faces across the whole texture
    naive = _bilinear_wrap(
        img,
        torch.stack([(su + 1) / 2, 1 - (sphere_uv(sphere)[:, 1] + 1) / 2], -1)[faces]
        .mean(1)
        .double()
        .numpy(),
    )
    assert np.abs(naive - want.double().numpy()).max(1)[seam.numpy()].max() > 0.3


def test_pose_reprojects(exported, model):
    _, out, bbox, img = exported
    pose = json.loads((out / "pose.json").read_text())
    x0, y0, x1, y1 = pose["crop_box_xyxy"]
    side = x1 - x0
    assert (
        side == y1 - y0
        and x0 <= bbox[0]
        and y0 <= bbox[1]
        and x1 >= bbox[2]
        and y1 >= bbox[3]
    )
    assert tuple(pose["crop_box_xyxy"]) == square_box(
        bbox, R.PAD_FACTOR
    )  # as preprocessing
    assert pose["image_size_wh"] == [90, 70]
    mesh = trimesh.load(out / "mesh.glb", force="mesh", process=False)
    verts = torch.tensor(mesh.vertices, dtype=torch.float32)[None]
    s, t, q = (
        torch.tensor([pose["s"]]),
        torch.tensor([pose["t"]]),
        torch.tensor([pose["q_wxyz"]]),
    )
    src = (
        torch.tensor([x0, y0])
        + (project(verts, s[None], t, q)[0, :, :2] + 1) / 2 * side
    )
    # the model's own projection of its own output, on the crop it gets
    crop, box = R.crop_image(R.load_image(img), bbox, SIZE)
    with torch.no_grad():
        o = model.eval()(crop[None])
    n_verts = o.verts.shape[1]
    ref = project(o.verts, o.cam.s, o.cam.t, o.cam.q)[0, :, :2]
    ref_src = torch.tensor(box[:2]) + (ref + 1) / 2 * side
    torch.testing.assert_close(src[:n_verts], ref_src, atol=1e-3, rtol=0)
    s_px, t_px = pose["s_px"], torch.tensor(pose["t_px"])
    qm = torch.tensor([pose["q_wxyz_model"]])
    px = project(o.verts, torch.tensor([[s_px]]), t_px[None], qm)[0, :, :2]
    torch.testing.assert_close(px, ref_src, atol=1e-3, rtol=0)


def test_crop_pixel_mapping():
    """A bright dot lands where crop_box says: source = box0 + (j + 0.5) * side / R."""
    img = np.zeros((60, 100, 3), np.uint8)
    img[40:42, 70:72] = 255  # centre (71, 41) in continuous pixels
    crop, box = R.crop_image(img, (50, 20, 90, 55), 32)
    j, i = np.unravel_index(crop.sum(0).argmax().item(), (32, 32))[::-1]
    side = box[2] - box[0]
    assert abs(box[0] + (j + 0.5) * side / 32 - 71) <= side / 32
    assert abs(box[1] + (i + 0.5) * side / 32 - 41) <= side / 32
    crop_full, box_full = R.crop_image(img, None, 32)  # whole image, squared, unpadded
    assert box_full == (0.0, -20.0, 100.0, 80.0) and crop_full[:, :6].abs().max() == 0


def test_turntable_has_five_views(exported):
    _, out, _, _ = exported
    w, h = Image.open(out / "turntable.png").size
    assert w == 5 * h


# ----------------------------------------------------------------------------- input


def test_image_modes(tmp_path):
    a = np.random.default_rng(0).integers(0, 256, (9, 11, 4), dtype=np.uint8)
    Image.fromarray(a[..., 0]).save(tmp_path / "grey.png")
    g = R.load_image(tmp_path / "grey.png")
    assert (
        g.shape == (9, 11, 3)
        and np.allclose(g[..., 0], a[..., 0] / 255)
        and np.allclose(g[..., 2], g[..., 0])
    )
    Image.fromarray(a, "RGBA").save(tmp_path / "rgba.png")
    want = a[..., :3] / 255 * (a[..., 3:] / 255)  # straight alpha over black
    np.testing.assert_allclose(R.load_image(tmp_path / "rgba.png"), want, atol=1 / 255)
    a16 = (np.arange(99, dtype=np.uint16).reshape(9, 11) * 661).astype(np.uint16)
    Image.fromarray(a16).save(tmp_path / "g16.png")
    assert Image.open(tmp_path / "g16.png").mode.startswith("I")
    np.testing.assert_allclose(
        R.load_image(tmp_path / "g16.png")[..., 1], a16 / 65535, atol=1e-6
    )
    m = np.zeros((9, 11), np.uint8)
    m[2:5, 3:7] = 1  # a 0/1 mask file works like a 0/255 one
    Image.fromarray(m).save(tmp_path / "m01.png")
    assert R.mask_bbox(R.load_mask(tmp_path / "m01.png")) == (3.0, 2.0, 7.0, 5.0)


def test_bad_inputs_in_folder(ckpt, tmp_path, capsys):
    d = tmp_path / "in"
    d.mkdir()
    good = [_photo(d / "good.jpg"), d / "grey.png", d / "rgba.png", d / "deep.png"]
    Image.open(good[0]).convert("L").save(good[1])
    rgba = np.asarray(Image.open(good[0]).convert("RGBA")).copy()
    rgba[..., 3] = 128
    Image.fromarray(rgba).save(good[2])
    Image.fromarray(np.asarray(Image.open(good[1]), np.uint16) * 257).save(good[3])
    bad = {
        "random.jpg": "not a readable image",
        "empty.png": "empty file",
        "text.png": "not a readable image",
        "huge.png": "too large",
        "bomb.png": "too large",
    }
    (d / "random.jpg").write_bytes(np.random.default_rng(0).bytes(3000))
    (d / "empty.png").write_bytes(b"")
    (d / "text.png").write_text("this is not an image\n")
    _png_header(d / "huge.png", 8500, 8000)  # 68 M > MAX_PIXELS, under PIL's bomb limit
    _png_header(d / "bomb.png", 30000, 30000)  # PIL's own decompression-bomb error
    (d / "notes.txt").write_text("skipped: not an image suffix")
    code, out, err = _run(
        capsys, d, "--checkpoint", ckpt, "--out", tmp_path / "out", "--batch-size", 3
    )
    assert code == 1
    for name, why in bad.items():
        line = next(ln for ln in err.splitlines() if name in ln)
        assert line.startswith("error: ") and why in line, line
    assert "4 reconstructed" in out and "5 failed" in out
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "deep",
        "good",
        "grey",
        "rgba",
    ]
    # grey and 16-bit (x 257) copies of the photo give the same crop, so the same mesh
    pg, p16 = (
        json.loads((tmp_path / "out" / n / "pose.json").read_text())
        for n in ("grey", "deep")
    )
    assert np.allclose(pg["q_wxyz"], p16["q_wxyz"], atol=1e-5)


def test_max_pixels_monkeypatched(ckpt, tmp_path, capsys, monkeypatch):
    img = _photo(tmp_path / "p.png")
    monkeypatch.setattr(images, "MAX_PIXELS", 1000)
    code, _, err = _run(capsys, img, "--checkpoint", ckpt, "--out", tmp_path / "o")
    assert code == 1 and f"{img}: image too large (90 x 70 > 1000 pixels)" in err


def test_bad_bbox_and_masks(ckpt, tmp_path, capsys):
    img = _photo(tmp_path / "p.png")  # 90 x 70
    out = tmp_path / "o"
    code, _, err = _run(
        capsys, img, "--checkpoint", ckpt, "--out", out, "--bbox", "100,10,120,30"
    )
    assert code == 1 and str(img) in err and "outside the 90 x 70 image" in err
    code, _, err = _run(
        capsys, img, "--checkpoint", ckpt, "--out", out, "--bbox", "10,10,5,30"
    )
    assert code == 1 and str(img) in err and "bad bbox" in err
    code, _, err = _run(
        capsys, img, "--checkpoint", ckpt, "--out", out, "--bbox", "1,2,3"
    )
    assert code == 2 and "x0,y0,x1,y1" in err
    Image.fromarray(np.full((30, 30), 255, np.uint8)).save(tmp_path / "small.png")
    code, _, err = _run(
        capsys,
        img,
        "--checkpoint",
        ckpt,
        "--out",
        out,
        "--mask",
        tmp_path / "small.png",
    )
    assert (
        code == 1
        and f"{tmp_path / 'small.png'}: mask is 30 x 30 but image {img} is 90 x 70"
        in err
    )
    Image.fromarray(np.zeros((70, 90), np.uint8)).save(tmp_path / "empty_mask.png")
    code, _, err = _run(
        capsys,
        img,
        "--checkpoint",
        ckpt,
        "--out",
        out,
        "--mask",
        tmp_path / "empty_mask.png",
    )
    assert code == 1 and f"{tmp_path / 'empty_mask.png'}: mask is empty" in err
    code, _, err = _run(
        capsys,
        img,
        "--checkpoint",
        ckpt,
        "--out",
        out,
        "--mask",
        tmp_path / "missing.png",
    )
    assert code == 1 and f"{tmp_path / 'missing.png'}: no such file" in err
    assert not out.exists()
    m = np.zeros((70, 90), np.uint8)
    m[20:40, 30:70] = 255
    Image.fromarray(m).save(tmp_path / "mask.png")
    other = _photo(tmp_path / "q.png", seed=1)
    code, _, err = _run(
        capsys,
        img,
        other,
        "--checkpoint",
        ckpt,
        "--out",
        out,
        "--mask",
        f"{img}={tmp_path / 'mask.png'}",
    )
    assert code == 0, err
    box = json.loads((out / "p" / "pose.json").read_text())["crop_box_xyxy"]
    assert tuple(box) == square_box((30, 20, 70, 40), R.PAD_FACTOR)
    code, _, err = _run(
        capsys, img, "--checkpoint", ckpt, "--out", out, "--bbox", f"{other}=1,1,9,9"
    )
    assert code == 2 and "not among the input images" in err


def test_bad_checkpoints(ckpt, tmp_path, capsys):
    img = _photo(tmp_path / "p.png")
    blob = torch.load(ckpt, weights_only=True)
    blob["format_version"] = FORMAT_VERSION + 1
    torch.save(blob, tmp_path / "v2.pt")
    code, _, err = _run(
        capsys, img, "--checkpoint", tmp_path / "v2.pt", "--out", tmp_path / "o"
    )
    assert code == 2 and str(tmp_path / "v2.pt") in err and "format_version" in err
    code, _, err = _run(
        capsys, img, "--checkpoint", tmp_path / "nope.pt", "--out", tmp_path / "o"
    )
    assert code == 2 and str(tmp_path / "nope.pt") in err and "no checkpoint" in err
    (tmp_path / "junk.pt").write_bytes(b"not a zip nor a pickle")
    code, _, err = _run(
        capsys, img, "--checkpoint", tmp_path / "junk.pt", "--out", tmp_path / "o"
    )
    assert (
        code == 2 and f"{tmp_path / 'junk.pt'}: not a readable MCMR checkpoint" in err
    )
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- batching


def test_batched_equals_single(ckpt, tmp_path, capsys):
    d = tmp_path / "five"
    d.mkdir()
    for k in range(5):
        _photo(d / f"im{k}.png", 60 + 7 * k, 50 + 5 * k, seed=k)
    outs = {}
    for bs, tt in ((2, 256), (1, 0)):
        code, out, err = _run(
            capsys,
            d,
            "--checkpoint",
            ckpt,
            "--out",
            tmp_path / f"b{bs}",
            "--batch-size",
            bs,
            "--device",
            "cpu",
            "--turntable-size",
            tt,
        )
        assert code == 0, err
        assert (
            "5 reconstructed" in out and "reconstruct" in err and "5/5" in err
        )  # tqdm bar
        outs[bs] = sorted((tmp_path / f"b{bs}").iterdir())
    assert [p.name for p in outs[2]] == [f"im{k}" for k in range(5)]
    assert all((p / "turntable.png").is_file() for p in outs[2])
    assert not any(
        (p / "turntable.png").exists() for p in outs[1]
    )  # --turntable-size 0
    for a, b in zip(outs[2], outs[1]):
        pa, pb = (json.loads((p / "pose.json").read_text()) for p in (a, b))
        for key in ("s", "t", "q_wxyz"):
            np.testing.assert_allclose(pa[key], pb[key], atol=1e-4)
        va, vb = (
            trimesh.load(p / "mesh.glb", force="mesh", process=False).vertices
            for p in (a, b)
        )
        np.testing.assert_allclose(va, vb, atol=1e-4)
        ta, tb = (np.asarray(Image.open(p / "texture.png"), np.int16) for p in (a, b))
        assert np.abs(ta - tb).max() <= 1  # 8-bit rounding of values within 1e-4
    assert (
        len({json.loads((p / "pose.json").read_text())["t"][0] for p in outs[2]}) == 5
    )


def test_bad_cli_arguments(ckpt, tmp_path, capsys):
    img = _photo(tmp_path / "p.png")
    code, _, err = _run(
        capsys, img, "--checkpoint", ckpt, "--out", tmp_path / "o", "--batch-size", 0
    )
    assert code == 2 and "--batch-size" in err
    code, _, err = _run(
        capsys,
        img,
        "--checkpoint",
        ckpt,
        "--out",
        tmp_path / "o",
        "--device",
        "nonsense",
    )
    assert code == 2 and "--device" in err
    code, _, err = _run(
        capsys,
        tmp_path,
        "--checkpoint",
        ckpt,
        "--out",
        tmp_path / "o",
        "--bbox",
        "1,2,3,4",
    )
    assert code == 2 and "is a folder" in err
    (tmp_path / "empty_dir").mkdir()
    code, _, err = _run(
        capsys, tmp_path / "empty_dir", "--checkpoint", ckpt, "--out", tmp_path / "o"
    )
    assert code == 1 and "folder has no image files" in err
