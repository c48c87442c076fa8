"""The pictures and numbers of ``docs/vtk_tutorial.md``: from ParaView screenshots to a
transfer function and back, with the command line alone.

The CT head (data at the box faces) with ParaView's "Black-Body Radiation" colour map and a
tent-shaped opacity function of its own (raw values 0–4095) is what a ParaView user has on
screen. VTK's GPU ray caster saves 8 + 2 screenshots of 128² (8-bit RGB PNG on ParaView's
background, sample distance one voxel as a state leaves it automatic); a state file holds
the first camera, the colour map, the opacity function and the unit distance, camera files
the others (``tests/cli/paraview_files.py``). Then, as the tutorial types them:

    dvr scene-from-paraview view.pvsm --volume ct_head.nrrd --camera cam1.pvcc … --out head_pv.toml
    dvr fit head_pv.toml --targets shots --heldout 2 --init scene --out run
    dvr export run --paraview head_fit.json

and VTK renders the exported preset again. Writes ``docs/img/vtk_tutorial_views.png``
(per held-out view: the screenshot, dvr's render of the fit, VTK's re-render of the
exported preset, the difference), ``docs/img/vtk_tutorial_tf.png`` (the report's TF plot,
copied from the run) and ``docs/generated/vtk_tutorial.md`` + ``vtk_tutorial.json`` (the
numbers the tutorial shows: it includes the table, so it quotes no number by hand).

    .venv/bin/python docs/figures/vtk_tutorial.py     # about 2 minutes on 2 cores
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "cli"))

import numpy as np  # noqa: E402

from paraview_files import write_state  # noqa: E402

BG = (0.32, 0.34, 0.43)
#: "Black-Body Radiation" on the head's raw values, and a tent of opacity on soft tissue/bone
RGB = [0.0, 0.0, 0.0, 0.0, 1600.0, 0.90196, 0.0, 0.0, 2400.0, 0.90196, 0.90196, 0.0,
       4095.0, 1.0, 1.0, 1.0]
OPACITY = [0.0, 0.0, 0.5, 0.0, 900.0, 0.0, 0.5, 0.4, 1500.0, 0.06, 0.5, 0.4, 2600.0, 0.02, 0.5, 0.0,
           4095.0, 0.05, 0.5, 0.0]
SIZE = 128


def main() -> int:
    from PIL import Image

    from dvr.cli import main as dvr
    from dvr.io import from_paraview, load_scene, load_transfer, write_paraview_camera
    from dvr.verify.vtk import psnr, render_vtk, screenshot_vtk

    from dvr import Camera
    from dvr.io import load_volume
    from fit.targets import heldout_cameras

    sc = load_scene(ROOT / "scenes" / "ct_head.toml")
    nrrd = ROOT / "scenes" / "data" / "ct_head.nrrd"
    # ParaView shows the file as it is; the shipped scene flips x and z (a half turn about
    # y) to stand the head upright, so its cameras take the same half turn about the centre
    vol = load_volume(nrrd, value_range=(0.0, 4095.0)).with_box("points")
    lo, hi = vol.value_range
    u = float(min(vol.spacing))
    c0 = np.asarray(vol.center)
    turn = np.array([-1.0, 1.0, -1.0])

    def turned(c):
        return Camera(tuple(c0 + turn * (np.asarray(c.eye) - c0)),
                      tuple(c0 + turn * (np.asarray(c.target) - c0)), tuple(turn * np.asarray(c.up)),
                      width=SIZE, height_px=SIZE, projection=c.projection, fov=c.fov, height=c.height)

    cams = [turned(c) for c in sc.cameras[:8]]
    cams += heldout_cameras(cams, 2)
    truth = from_paraview({"ColorSpace": "RGB", "RGBPoints": RGB, "Points": OPACITY}, knots=512,
                          value_range=(lo, hi), unit_distance=u)
    img_dir, gen = ROOT / "docs" / "img", ROOT / "docs" / "generated"
    with tempfile.TemporaryDirectory(prefix="dvr-vtk-tutorial-") as tmp:
        t = Path(tmp)
        shots = t / "shots"
        screenshot_vtk(vol, truth, cams, shots, sample_distance=u, unit_distance=u, background=BG)
        write_state(t / "view.pvsm", cams[0], rgb_points=RGB, opacity_points=OPACITY, color_space="RGB",
                    unit_distance=u, background=BG, volume_file=nrrd)
        extra = []
        for i, c in enumerate(cams[1:], 1):
            write_paraview_camera(t / f"cam{i}.pvcc", c)
            extra += ["--camera", str(t / f"cam{i}.pvcc")]
        scene = t / "head_pv.toml"
        assert dvr(["scene-from-paraview", str(t / "view.pvsm"), "--volume", str(nrrd), "--out",
                    str(scene), *extra]) == 0
        run = t / "run"
        assert dvr(["fit", str(scene), "--targets", str(shots), "--heldout", "2", "--init", "scene",
                    "--out", str(run), "--no-progress"]) == 0
        assert dvr(["export", str(run), "--paraview", str(t / "head_fit.json")]) == 0
        m = json.loads((run / "metrics.json").read_text())
        ps = load_scene(scene)
        fitted = load_transfer(run / "transfer.toml")
        back = from_paraview(json.loads((t / "head_fit.json").read_text()), knots=1024,
                             value_range=(lo, hi), unit_distance=u)
        held = cams[8:]
        tg = [np.asarray(Image.open(shots / f"view_{i:03d}.png"), np.float32) / 255 for i in (8, 9)]
        from dvr import render

        fit_imgs = render(ps.volume, fitted, held, ps.settings)
        vtk_imgs = render_vtk(vol, back, held, sample_distance=u, unit_distance=u, background=BG)
        start = render(ps.volume, ps.transfer, held, ps.settings)
        rows = []
        for i in range(2):
            rows.append({"view": 8 + i, "psnr_dvr_fit": psnr(fit_imgs[i][..., :3], tg[i], peak=1.0),
                         "psnr_vtk_export": psnr(vtk_imgs[i][..., :3], tg[i], peak=1.0),
                         "psnr_state_tf": psnr(start[i][..., :3], tg[i], peak=1.0)})
        _figure(img_dir / "vtk_tutorial_views.png", tg, fit_imgs, vtk_imgs, rows)
        tf_png = run / "fit_tf.png"
        if tf_png.is_file():
            shutil.copyfile(tf_png, img_dir / "vtk_tutorial_tf.png")
        out = {"size": SIZE, "views": 8, "heldout": 2, "unit_distance": u, "knots": fitted.knots,
               "heldout_psnr_fit": m["heldout"]["psnr"], "train_psnr_fit": m["train"]["psnr"],
               "status": m.get("status"), "rows": rows,
               "command": "python docs/figures/vtk_tutorial.py"}
    (gen / "vtk_tutorial.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = ["| held-out view | the state's TF in dvr | dvr's render of the fit | VTK's re-render of the export |",
             "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['view']} | {r['psnr_state_tf']:.1f} dB | {r['psnr_dvr_fit']:.1f} dB | "
                     f"{r['psnr_vtk_export']:.1f} dB |")
    (gen / "vtk_tutorial.md").write_text("\n".join(lines) + "\n")
    print(json.dumps(out))
    return 0


def _figure(path, targets, fits, vtks, rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(targets), 4, figsize=(11, 2.9 * len(targets)))
    for i, (t, f, v, r) in enumerate(zip(targets, fits, vtks, rows)):
        diff = np.abs(v[..., :3] - t).max(axis=2) * 255
        panels = [(t, f"screenshot (VTK), view {r['view']}"),
                  (np.clip(f[..., :3], 0, 1), f"dvr, the fit: {r['psnr_dvr_fit']:.1f} dB"),
                  (np.clip(v[..., :3], 0, 1), f"VTK, exported preset: {r['psnr_vtk_export']:.1f} dB")]
        for ax, (im, title) in zip(axes[i], panels):
            ax.imshow(im, interpolation="nearest")
            ax.set_title(title, fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        h = axes[i, 3].imshow(diff, cmap="magma", vmin=0, vmax=max(4.0, float(diff.max())))
        axes[i, 3].set_title("|VTK re-render − screenshot|", fontsize=9)
        axes[i, 3].set_xticks([])
        axes[i, 3].set_yticks([])
        fig.colorbar(h, ax=axes[i, 3], fraction=0.046, label="8-bit levels")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
