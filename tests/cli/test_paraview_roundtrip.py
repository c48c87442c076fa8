"""From ParaView screenshots, a state file and the volume to a transfer function that VTK
renders back, with the command line alone (issue: "the way back").

Method: the fuel simulation (64 × 33 × 32, data clear of the faces) and a ParaView colour
map (Lab space) with its own 4-point opacity function on raw values 0–255 are the truth.
VTK's GPU ray caster saves 6 screenshots of 40² on ParaView's background as 8-bit RGB
PNGs (``screenshot_vtk``, sample distance 1 voxel: the automatic sample distance a state
records). A ``.pvsm`` holds the first camera, the colour map, the opacity function and the
unit distance; ``.pvcc`` files hold the other five cameras. Then ``dvr
scene-from-paraview`` → ``dvr fit --targets`` (16 knots from the state's TF, the last two
screenshots held out) → ``dvr export --paraview``; the exported preset, read back as
ParaView reads it, is rendered by VTK on the held-out cameras and must match the
held-out screenshots to ≥ 40 dB (RGB, peak 1). Also checked: the scene has the points
box and VTK's sample placement, the TF error of the fit against the truth (≤ 5 %), and
that the error bars are finite where the fit is identifiable.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("vtk")

from dvr.cli import main  # noqa: E402
from dvr.io import from_paraview, load_scene, load_transfer, write_paraview_camera  # noqa: E402
from dvr.verify.vtk import psnr, render_vtk, screenshot_vtk  # noqa: E402

from paraview_files import write_state  # noqa: E402  (tests/cli/paraview_files.py)

ROOT = Path(__file__).resolve().parents[2]
BG = (0.32, 0.34, 0.43)
RGB = [0.0, 0.267, 0.005, 0.329, 80.0, 0.128, 0.567, 0.551, 170.0, 0.369, 0.789, 0.383,
       255.0, 0.993, 0.906, 0.144]
OPACITY = [0.0, 0.0, 0.5, 0.0, 25.0, 0.0, 0.5, 0.0, 120.0, 0.25, 0.5, 0.0, 255.0, 0.5, 0.5, 0.0]


def test_screenshots_to_preset_and_back(tmp_path, capsys):
    sc = load_scene(ROOT / "scenes" / "fuel.toml")
    vol = sc.volume.with_box("points")
    assert tuple(vol.value_range) == (0.0, 255.0)
    u = float(min(vol.spacing))
    cams = [c.with_size(40, 40) for c in sc.cameras[:6]]
    truth = from_paraview({"ColorSpace": "Lab", "RGBPoints": RGB, "Points": OPACITY}, knots=256,
                          unit_distance=u)
    shots = tmp_path / "shots"
    screenshot_vtk(vol, truth, cams, shots, sample_distance=u, unit_distance=u, background=BG)
    state = write_state(tmp_path / "view.pvsm", cams[0], rgb_points=RGB, opacity_points=OPACITY,
                        color_space="Lab", unit_distance=u, background=BG,
                        volume_file=ROOT / "scenes" / "data" / "fuel.nrrd")
    pvcc = []
    for i, c in enumerate(cams[1:], 1):
        write_paraview_camera(tmp_path / f"cam{i}.pvcc", c)
        pvcc += ["--camera", str(tmp_path / f"cam{i}.pvcc")]
    scene = tmp_path / "fuel_pv.toml"
    assert main(["scene-from-paraview", str(state), "--volume", str(ROOT / "scenes" / "data" / "fuel.nrrd"),
                 "--out", str(scene), "--knots", "16", *pvcc]) == 0
    got = load_scene(scene)
    assert got.volume.box == "points" and got.settings.samples == "vtk"
    assert got.settings.step == pytest.approx(1.0) and got.settings.background == pytest.approx(BG)
    for a, b in zip(got.cameras, cams):
        assert np.allclose(a.eye, b.eye) and a.fov == pytest.approx(b.fov)
    run = tmp_path / "run"
    assert main(["fit", str(scene), "--targets", str(shots), "--heldout", "2", "--init", "scene",
                 "--out", str(run), "--no-progress", "--no-images"]) == 0
    m = json.loads((run / "metrics.json").read_text())
    fitted = load_transfer(run / "transfer.toml")
    pv = tmp_path / "fit.json"
    capsys.readouterr()
    assert main(["export", str(run), "--paraview", str(pv)]) == 0
    printed = capsys.readouterr().out
    assert "unit distance" in printed.lower() or str(u) in printed
    back = from_paraview(json.loads(pv.read_text()), knots=1024, value_range=(0.0, 255.0),
                         unit_distance=u)
    held = cams[4:]
    tg = [np.asarray(Image.open(shots / f"view_{i:03d}.png"), np.float32) / 255 for i in (4, 5)]
    again = render_vtk(vol, back, held, sample_distance=u, unit_distance=u, background=BG)
    for a, t in zip(again, tg):
        p = psnr(a[..., :3], t, peak=1.0)
        print(f"\n  VTK re-render of the exported preset vs the held-out screenshot: {p:.1f} dB")
        assert p >= 40.0
    assert m["heldout"]["psnr"] >= 40.0
    # the fitted TF itself, against the truth where the images see it
    s = np.linspace(0, 1, 200)
    vis = (s > 30 / 255) & (s < 0.9)
    ka, kb = np.interp(s, fitted.positions, fitted.absorption), np.interp(s, truth.positions, truth.absorption)
    assert np.sqrt(np.mean((ka - kb)[vis] ** 2) / np.mean(kb[vis] ** 2)) <= 0.05
    sig = np.asarray(m["uncertainty"]["absorption"], float)
    ident = np.asarray(m["uncertainty"]["identifiable"], bool)
    assert ident.any() and np.all(np.isfinite(sig[ident]))
