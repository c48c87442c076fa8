"""``dvr export``: a real (tiny) fit run folder goes out as a ParaView preset, a Slicer
``.vp`` and a CSV that read back as the fitted TF; bad input is one line and exit 2.

Method: ``dvr fit`` on a 24³ Gaussian-blob scene (4 views of 24², R = 8, 2 iterations, a
few seconds), then ``dvr export``; the files are checked against the run's
``transfer.toml`` with the closed forms of ``dvr.io.presets`` (α = 1 − e^{−κu}, colour
q/κ where visible and ≤ 1), the value range and spacing the scene gives.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import tomli_w

from dvr.cli import main
from dvr.io import load_scene, load_transfer, read_csv, read_vp

SCENE = {
    "volume": {"analytic": "gaussian_blobs", "shape": [24, 24, 24], "range": [-0.5, 1.5],
               "spacing": [0.5, 0.25, 0.75]},
    "transfer": {"points": [0.0, 0.3, 0.45, 0.6, 1.0], "absorption": [0.0, 0.4, 0.0, 1.6, 2.4],
                 "emission": [[0, 0, 0], [0.3, 0.2, 0.1], [0, 0, 0], [1.2, 1.1, 1.0],
                              [1.8, 1.8, 1.7]], "knots": 8},
    "render": {"width": 24, "height": 24, "step": 0.5},
    "views": {"kind": "orbit", "count": 4, "distance": 1.3, "elevation": 20.0},
}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    scene = d / "tiny.toml"
    scene.write_bytes(tomli_w.dumps(SCENE).encode())
    out = d / "run"
    assert main(["fit", str(scene), "--out", str(out), "--knots", "8", "--max-steps", "2",
                 "--heldout", "1", "--no-progress", "--no-images"]) == 0
    return out, scene


def _lines(capsys):
    cap = capsys.readouterr()
    return cap.out.splitlines(), cap.err.strip().splitlines()


def test_export_writes_the_three_files(run, tmp_path, capsys):
    out, scene = run
    capsys.readouterr()
    pv, vp, cs = tmp_path / "fit.json", tmp_path / "fit.vp", tmp_path / "fit.csv"
    assert main(["export", str(out), "--paraview", str(pv), "--slicer", str(vp),
                 "--csv", str(cs)]) == 0
    lines, _ = _lines(capsys)
    print("\n".join(lines))
    assert lines[0].startswith(f"{pv}: ParaView preset, 8 points over values [-0.5, 1.5]")
    assert "Use preset range" in lines[0] and "Unit Distance to 0.25" in lines[0]
    assert lines[1].startswith(f"{vp}: 3D Slicer volume property") and lines[2].startswith(f"{cs}:")
    tf = load_transfer(out / "transfer.toml")
    m = json.loads((out / "metrics.json").read_text())
    vol = load_scene(scene).volume
    assert tuple(vol.value_range) == (-0.5, 1.5) and min(vol.spacing) == 0.25
    doc = json.loads(pv.read_text())[0]
    rgb, op = np.asarray(doc["RGBPoints"]).reshape(-1, 4), np.asarray(doc["Points"]).reshape(-1, 4)
    np.testing.assert_allclose(rgb[:, 0], -0.5 + 2.0 * tf.positions, rtol=0, atol=1e-15)
    np.testing.assert_allclose(op[:, 1], -np.expm1(-0.25 * tf.absorption), rtol=1e-14)
    # a knot sets its colour when κ is identifiable and every colour channel is known to
    # σ_q/κ ≤ 0.25 (dvr.cli.export.COLOUR_SIGMA_MAX)
    sk = np.asarray(m["uncertainty"]["absorption"])
    sq = np.asarray(m["uncertainty"]["emission"])
    with np.errstate(divide="ignore", invalid="ignore"):
        ident = (sk <= tf.absorption) & (tf.absorption > 0) & (sq.max(axis=1) / tf.absorption <= 0.25)
    c = tf.emission / tf.absorption[:, None]
    good = ident & (op[:, 1] >= 1e-3) & (c.max(axis=1) <= 1)
    assert good.sum() >= 2
    np.testing.assert_allclose(rgb[good, 1:], c[good], rtol=1e-12)
    clipped = ident & (op[:, 1] >= 1e-3) & (c.max(axis=1) > 1)
    lost = [ln for ln in lines if ln.startswith("lost (")]
    assert len([ln for ln in lost if "clipped" in ln]) == clipped.sum() > 0  # truth has q/κ 1.2
    prop = read_vp(vp)
    np.testing.assert_allclose(prop.scalar_opacity[:, 1], -np.expm1(-tf.absorption), rtol=1e-14)
    back = read_csv(cs, knots=tf.knots)
    np.testing.assert_array_equal(back.emission, tf.emission)
    np.testing.assert_array_equal(back.absorption, tf.absorption)
    # given values replace the scene's (which is then not read)
    pv2 = tmp_path / "given.json"
    assert main(["export", str(out), "--paraview", str(pv2), "--unit-distance", "2",
                 "--value-range", "0", "4095"]) == 0
    op2 = np.asarray(json.loads(pv2.read_text())[0]["Points"]).reshape(-1, 4)
    np.testing.assert_allclose(op2[:, 0], 4095 * tf.positions, atol=1e-12)
    np.testing.assert_allclose(op2[:, 1], -np.expm1(-2.0 * tf.absorption), rtol=1e-14)


@pytest.mark.parametrize("argv, words", [
    (["{run}"], "parameter '--paraview' got None; valid: at least one output"),
    (["{tmp}", "--paraview", "{tmp}/a.json"], "parameter 'RUN' got '{tmp}'; valid: a dvr fit run "
                                              "folder (this one has no transfer.toml and no metrics.json)"),
    (["{tmp}/nope", "--csv", "{tmp}/a.csv"], "valid: an existing dvr fit run folder"),
    (["{run}", "--paraview", "{tmp}/a.vp"], "parameter '--paraview' got '{tmp}/a.vp'; valid: a file "
                                            "name ending in .json"),
    (["{run}", "--slicer", "{tmp}/exists.vp"], "valid: a file that does not exist yet (or --overwrite)"),
    (["{run}", "--csv", "{tmp}"], "parameter '--csv' got '{tmp}'; valid: a file name ending in .csv"),
    (["{run}", "--paraview", "{tmp}/a.json", "--unit-distance", "0"],
     "parameter '--unit-distance' got 0.0; valid: a distance > 0"),
    (["{run}", "--paraview", "{tmp}/a.json", "--value-range", "3", "1"],
     "parameter '--value-range' got [3.0, 1.0]; valid: LO HI"),
    (["{run}", "--paraview", "{tmp}/a.json", "--value-range", "nan", "1"], "parameter '--value-range'"),
    (["{run}", "--paraview", "{tmp}/a.json", "--slicer", "{tmp}/a.json"], "valid: a file name ending in .vp"),
])
def test_bad_input_is_one_line_and_exit_2(run, tmp_path, capsys, argv, words):
    out, _ = run
    (tmp_path / "exists.vp").write_text("x")
    sub = {"run": str(out), "tmp": str(tmp_path)}
    argv = [a.format(**sub) for a in argv]
    capsys.readouterr()
    assert main(["export", *argv]) == 2
    _, err = _lines(capsys)
    print(err)
    assert len(err) == 1 and err[0].startswith("dvr export: error: dvr export(): ")
    assert words.format(**sub) in err[0]
    assert not (tmp_path / "a.json").exists()


def test_overwrite_and_a_run_whose_scene_is_gone(run, tmp_path, capsys):
    out, _ = run
    p = tmp_path / "o.json"
    p.write_text("old")
    assert main(["export", str(out), "--paraview", str(p), "--overwrite"]) == 0
    assert json.loads(p.read_text())[0]["Name"] == "dvr fit"
    # a copy of the run whose metrics.json names a scene that is not there
    copy = tmp_path / "copy"
    copy.mkdir()
    (copy / "transfer.toml").write_bytes((out / "transfer.toml").read_bytes())
    m = json.loads((out / "metrics.json").read_text())
    m["cli_options"]["scene"] = m["scene"] = str(tmp_path / "gone.toml")
    (copy / "metrics.json").write_text(json.dumps(m))
    capsys.readouterr()
    assert main(["export", str(copy), "--paraview", str(tmp_path / "c.json")]) == 2
    _, err = _lines(capsys)
    assert len(err) == 1 and "is not found from here" in err[0] and "--value-range LO HI" in err[0]
    assert main(["export", str(copy), "--paraview", str(tmp_path / "c.json"),
                 "--value-range", "0", "1", "--unit-distance", "1"]) == 0
    (copy / "metrics.json").write_text("{not json")
    capsys.readouterr()
    assert main(["export", str(copy), "--csv", str(tmp_path / "c.csv")]) == 2
    _, err = _lines(capsys)
    assert len(err) == 1 and "metrics.json is valid JSON" in err[0]
