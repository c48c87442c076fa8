"""Screenshots as fit targets (``fit.targets``, ``dvr fit --targets`` with PNG files, a
scene's ``[[camera]] image``): 8-bit RGB targets without alpha fitted against a non-black
background reproduce the images to their quantisation level; a painted overlay is
harmless under ``--mask-rect`` and harmful without it; the quantisation floor of σ; and the
one-line errors of every bad input."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import tomli_w
from PIL import Image

from dvr.cli import main
from dvr.io import read_exr, scene_from_dict
from fit.driver import fit
from fit.metrics import psnr
from fit.problem import FitProblem
from fit.targets import Targets, mask_weights, read_targets

from conftest import R, SCENE

BG = [0.3, 0.4, 0.5]
OVERLAY = (2, 2, 11, 9)  # x0, y0, x1, y1: an "orientation axes" box in the top-left corner


@pytest.fixture(scope="module")
def truth():
    """The tiny scene on a blue-grey background, its exact renders ``(4, 24, 24, 4)`` and
    their 8-bit codes (RGB only, no alpha: a screenshot)."""
    doc = copy.deepcopy(SCENE)
    doc["render"]["background"] = BG
    sc = scene_from_dict(doc)
    imgs = np.stack(sc.render())
    codes = np.clip(np.round(imgs[..., :3] * 255), 0, 255).astype(np.uint8)
    return doc, sc, imgs, codes


def _write_views(d, codes, suffix=".png"):
    d.mkdir(parents=True, exist_ok=True)
    for i, c in enumerate(codes):
        Image.fromarray(c).save(d / f"view_{i:03d}{suffix}")
    return d


def _start_doc(doc, with_images=None):
    """The scene a fit starts from: the true TF scaled by 0.6 (``--init scene``), its orbit
    as explicit cameras (with ``image`` files when given)."""
    d = copy.deepcopy(doc)
    d["transfer"]["absorption"] = [0.6 * a for a in doc["transfer"]["absorption"]]
    d["transfer"]["emission"] = [[0.6 * x for x in e] for e in doc["transfer"]["emission"]]
    if with_images is not None:
        cams = scene_from_dict(doc).to_dict()["camera"]
        for c, img in zip(cams, with_images):
            c["image"] = img
        d.pop("views")
        d["camera"] = cams
    return d


def _fit(tmp_path, name, doc, *extra, init="scene", steps=10):
    sp = tmp_path / f"{name}.toml"
    sp.write_bytes(tomli_w.dumps(doc).encode())
    out = tmp_path / name
    argv = ["fit", str(sp), "--out", str(out), "--knots", str(R), "--no-progress", "--init", init,
            "--max-steps", str(steps), "--heldout", "0", *extra]
    assert main(argv) == 0
    fitted = np.stack([read_exr(out / "fitted" / f"view_{i:03d}.exr") for i in range(4)])
    return fitted, json.loads((out / "metrics.json").read_text())


def test_read_png_targets_exact_and_alpha_unused(tmp_path, truth):
    _, sc, _, codes = truth
    t = read_targets(_write_views(tmp_path / "tg", codes), 4, 24, 24, background=BG)
    assert isinstance(t, Targets) and t.step == 1 / 255 and t.encoding == "linear"
    np.testing.assert_array_equal(t.images[..., :3], (codes / 255.0).astype(np.float32))
    assert not t.has_alpha.any() and np.all(t.images[..., 3] == 0)
    w = t.weights()
    assert np.all(w[..., :3] == 1) and np.all(w[..., 3] == 0)
    p = FitProblem.from_scene(sc, targets=t, knots=R, heldout=0)
    assert np.all(p.res_weight[:, 3] == 0) and np.all(p.res_weight[:, :3] > 0)
    assert p.quantisation == 1 / 255
    assert p.noise_floor == pytest.approx(1 / 255 / math.sqrt(12) / p.peak, rel=1e-12)


def test_fit_png_targets_on_a_background_to_quantisation_level(tmp_path, truth):
    """8-bit RGB screenshots named by the scene's [[camera]] image (no --targets), fitted
    from the flat start (no prior; about 50 iterations reach the 8-bit level)."""
    doc, _, imgs, codes = truth
    _write_views(tmp_path / "shots", codes)
    names = [f"shots/view_{i:03d}.png" for i in range(4)]
    fitted, m = _fit(tmp_path, "scene_images", _start_doc(doc, names), "--smoothness", "0",
                     init="flat", steps=70)
    assert psnr(fitted, codes / 255.0) >= 50 and psnr(fitted, imgs) >= 50
    assert m["problem"]["quantisation"] == 1 / 255 and m["problem"]["views"] == 4


def test_fit_png_targets_from_the_scene_transfer(tmp_path, truth):
    """The same targets in a --targets folder, from a start far off (the true TF × 0.6)."""
    doc, _, imgs, codes = truth
    fitted, _ = _fit(tmp_path, "from_scene", _start_doc(doc), "--targets",
                     str(_write_views(tmp_path / "tg", codes)))
    start = np.stack(scene_from_dict(_start_doc(doc)).render())
    assert psnr(start, imgs) < 30  # the start is far off
    assert psnr(fitted, codes / 255.0) >= 45 and psnr(fitted, imgs) >= 45


def test_mask_rect_removes_a_painted_overlay(tmp_path, truth):
    doc, _, imgs, codes = truth
    painted = codes.copy()
    x0, y0, x1, y1 = OVERLAY
    painted[:, y0:y1, x0:x1] = 255  # a bright overlay on every view
    tg = _write_views(tmp_path / "painted", painted)
    masked, _ = _fit(tmp_path, "masked", _start_doc(doc), "--targets", str(tg),
                     "--mask-rect", f"*:{x0},{y0},{x1},{y1}")
    plain, _ = _fit(tmp_path, "plain", _start_doc(doc), "--targets", str(tg))
    assert psnr(masked, imgs) >= 45
    assert psnr(plain, imgs) < psnr(masked, imgs) - 10


def test_mask_file_and_rects_agree(tmp_path):
    m = np.full((24, 24), 255, np.uint8)
    m[2:9, 2:11] = 0
    Image.fromarray(m).save(tmp_path / "mask.png")
    a = mask_weights(4, 24, 24, mask=tmp_path / "mask.png")
    b = mask_weights(4, 24, 24, rects=["*:2,2,11,9"])
    np.testing.assert_array_equal(a, b)
    assert a.shape == (4, 24, 24) and a.sum() == 4 * (24 * 24 - 7 * 9)
    d = tmp_path / "masks"
    d.mkdir()
    for i in range(4):
        Image.fromarray(m if i == 1 else np.full((24, 24), 9, np.uint8)).save(d / f"mask_{i:03d}.png")
    c = mask_weights(4, 24, 24, mask=d, rects=["3:0,0,1,1"])
    assert c[1].sum() == 24 * 24 - 63 and c[0].sum() == 24 * 24 and c[3].sum() == 24 * 24 - 1


def test_quantisation_floor_of_the_noise(truth):
    _, sc, imgs, _ = truth
    step = 0.05  # a coarse code: its floor lies far above the residuals of exact targets
    t = Targets(imgs.copy(), np.ones(4, bool), step, "linear", [])
    floor = step / math.sqrt(12)
    small = FitProblem.from_scene(sc, targets=t, knots=R, heldout=0, noise=1e-6, smoothness=0.0)
    assert small.noise_sigma == pytest.approx(floor / small.peak, rel=1e-12)
    big = FitProblem.from_scene(sc, targets=t, knots=R, heldout=0, noise=0.5, smoothness=0.0)
    assert big.noise_sigma == 0.5
    pix = FitProblem.from_scene(sc, targets=t, knots=R, heldout=0, smoothness=0.0,
                                noise=np.full((4, 24, 24), 1e-6))
    assert pix.noise_sigma == pytest.approx(floor / pix.peak, rel=1e-6)
    est = FitProblem.from_scene(sc, targets=t, knots=R, heldout=0, smoothness=0.0)
    assert est.noise_sigma is None
    r = fit(est, "lm", init="scene", max_steps=1, progress=False)
    assert r.evidence["sigma"] == pytest.approx(floor / est.peak, rel=1e-9)
    float_targets = FitProblem.from_scene(sc, targets=imgs, knots=R, heldout=0, smoothness=0.0)
    r0 = fit(float_targets, "lm", init="scene", max_steps=1, progress=False)
    assert r0.evidence["sigma"] < 1e-3 * floor / est.peak  # exact targets: no floor


def test_background_mismatch_warns_naming_both_colours(tmp_path, truth):
    _, _, _, codes = truth
    tg = _write_views(tmp_path / "tg", codes)
    with pytest.warns(UserWarning) as rec:
        read_targets(tg, 4, 24, 24, background=[0, 0, 0])
    (w,) = rec  # one warning for all views
    assert str(w.message) == ("load_targets(): parameter 'directory (view_000.png)' (and 3 more of the "
                              "4 views): the image's border colour [0.302, 0.400, 0.502] differs from "
                              "the scene's [render] background [0.000, 0.000, 0.000] (fitted against "
                              "it): set background to the screenshot's background colour")
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_targets(tg, 4, 24, 24, background=BG)  # the right background: silent


def test_read_targets_errors(tmp_path, truth):
    _, _, _, codes = truth
    good = _write_views(tmp_path / "good", codes)
    mixed = _write_views(tmp_path / "mixed", codes[:3])
    Image.fromarray(codes[3]).save(mixed / "view_003.tif")
    small = _write_views(tmp_path / "small", codes[:, :20])
    two = _write_views(tmp_path / "two", codes)
    Image.new("LA", (24, 24)).save(two / "view_002.png")
    cmyk = _write_views(tmp_path / "cmyk", codes, ".tif")
    Image.new("CMYK", (24, 24)).save(cmyk / "view_001.tif")
    (tmp_path / "empty").mkdir()
    cases = [(mixed, ValueError, "target views of one format (found png, tiff"),
             (small, ValueError, "parameter 'directory (view_000.png)' got"),
             (two, ValueError, "parameter 'directory (view_002.png)'"),
             (cmyk, ValueError, "parameter 'directory (view_001.tif)'"),
             (tmp_path / "empty", FileNotFoundError, "it holds none"),
             (tmp_path / "nowhere", FileNotFoundError, "an existing directory")]
    for d, exc, text in cases:
        with pytest.raises(exc) as ei:
            read_targets(d, 4, 24, 24)
        m = str(ei.value)
        assert m.startswith("load_targets(): parameter 'directory") and "valid: " in m and text in m, m
    with pytest.raises(ValueError, match=r"valid: an image of the scene's size 24×24 \(width × height, "
                                         r"\[render\] width and height\); this one is 24×20"):
        read_targets(small, 4, 24, 24)  # 20 rows
    with pytest.raises(ValueError, match="'linear' for OpenEXR targets"):
        from dvr.io import write_exr
        e = tmp_path / "exr"
        e.mkdir()
        for i in range(4):
            write_exr(e / f"view_{i:03d}.exr", np.zeros((24, 24, 4), np.float32))
        read_targets(e, 4, 24, 24, encoding="srgb")
    with pytest.raises(FileNotFoundError, match=r"view_000.png … view_004.png .*; missing: \['view_004.png'\]"):
        read_targets(good, 5, 24, 24)


def test_fit_cli_bad_input_is_one_line(tmp_path, truth, capsys, scene_file):
    doc, _, _, codes = truth
    tg = _write_views(tmp_path / "tg", codes)
    sp = tmp_path / "s.toml"
    sp.write_bytes(tomli_w.dumps(doc).encode())
    m = tmp_path / "m.png"
    Image.new("L", (20, 24), 255).save(m)
    base = ["fit", str(sp), "--out", str(tmp_path / "o"), "--knots", str(R), "--no-progress",
            "--targets", str(tg)]
    cases = [
        (["--mask-rect", "0:1,2,3"], "parameter '--mask-rect' got '0:1,2,3'", "'VIEW:x0,y0,x1,y1'"),
        (["--mask-rect", "*:0,0,30,4"], "parameter '--mask-rect' got '*:0,0,30,4'",
         "a rectangle inside the 24×24 image"),
        (["--mask-rect", "7:0,0,3,4"], "parameter '--mask-rect' got '7:0,0,3,4'", "a view index in [0, 4)"),
        (["--mask-rect", "1:5,0,3,4"], "parameter '--mask-rect'", "0 <= x0 < x1 <= 24"),
        (["--mask", str(m)], "parameter '--mask' got", "a mask of the scene's size 24×24"),
        (["--mask", str(tmp_path / "no.png")], "parameter '--mask' got", "an existing mask image"),
    ]
    for extra, where, why in cases:
        assert main(base + extra) == 2, extra
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("dvr fit: error: dvr fit(): "), err
        assert where in err and why in err, err
    # synthetic targets take no encoding or mask
    assert main(["fit", str(sp), "--out", str(tmp_path / "o"), "--targets-encoding", "srgb"]) == 2
    err = capsys.readouterr().err
    assert "parameter '--targets-encoding' got 'srgb'" in err and "only with target images" in err
    # a scene's images: all cameras or none
    d = _start_doc(doc, ["a.png", "b.png", "c.png", "d.png"])
    del d["camera"][2]["image"]
    sp2 = tmp_path / "half.toml"
    sp2.write_bytes(tomli_w.dumps(d).encode())
    assert main(["fit", str(sp2), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "parameter '[[camera]][2].image' got None" in err and "3 of 4 name one" in err
    # a scene image that is missing names the camera
    sp3 = tmp_path / "missing.toml"
    sp3.write_bytes(tomli_w.dumps(_start_doc(doc, ["a.png", "b.png", "c.png", "d.png"])).encode())
    assert main(["fit", str(sp3), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "parameter 'scene [[camera]].image[0]' got" in err and "a.png" in err, err


def test_scene_image_key(tmp_path, truth):
    from dvr.io import load_scene, save_scene

    doc, _, _, codes = truth
    _write_views(tmp_path / "shots", codes)
    d = _start_doc(doc, [f"shots/view_{i:03d}.png" for i in range(4)])
    (tmp_path / "a").mkdir()
    sp = tmp_path / "a" / "s.toml"
    d["volume"] = doc["volume"]
    for c in d["camera"]:
        c["image"] = "../" + c["image"]
    sp.write_bytes(tomli_w.dumps(d).encode())
    sc = load_scene(sp)
    assert sc.camera_images == [(tmp_path / "shots" / f"view_{i:03d}.png").resolve() for i in range(4)]
    save_scene(sc, tmp_path / "copy.toml")  # written relative to the new file's folder
    assert [c["image"] for c in load_scene(tmp_path / "copy.toml").doc["camera"]] == \
        [f"shots/view_{i:03d}.png" for i in range(4)]
    with_views = dict(d, views=doc["views"])
    with pytest.raises(ValueError, match=r"parameter '\[views\]' got 'a \[views\] table'; valid: no "
                                         r"\[views\] in a scene whose cameras name their target images"):
        scene_from_dict(with_views, tmp_path / "a")
    d["camera"][1]["image"] = ""
    with pytest.raises(ValueError, match=r"parameter '\[\[camera\]\]\[1\]\.image' got ''; valid: an image "
                                         r"file path"):
        scene_from_dict(d, tmp_path / "a")


def test_mask_folder_missing_a_view(tmp_path):
    (tmp_path / "m").mkdir()
    Image.new("L", (24, 24), 1).save(tmp_path / "m" / "mask_000.png")
    with pytest.raises(FileNotFoundError, match=r"mask_weights\(\): parameter '--mask' got .*; valid: a "
                                                r"directory with mask_000\.png … mask_002\.png .*missing: "
                                                r"\['mask_001\.png', 'mask_002\.png'\]"):
        mask_weights(3, 24, 24, mask=tmp_path / "m")
