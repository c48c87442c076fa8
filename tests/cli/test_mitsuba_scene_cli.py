"""``dvr mitsuba-scene --background``: the exported scenes show something.

Method: a small analytic scene with a dark blue background is exported through the
command line; the constant emitter's radiance is read back from each XML file. By
default ``transmittance.xml`` is backlit in white (the medium emits nothing there, so on
the scene's dark background it would be all but invisible) and ``emission.xml`` keeps the
scene's background; ``--background`` sets both; bad values exit with status 2 and a
message naming the flag.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import tomli_w

from dvr.cli import main

SCENE = {
    "volume": {"analytic": "gaussian_blobs", "shape": [12, 12, 12], "range": [0.0, 1.0]},
    "transfer": {"points": [0.0, 1.0], "absorption": [0.0, 0.3], "emission": [[0, 0, 0], [0.3, 0.3, 0.3]]},
    "render": {"width": 8, "height": 8, "background": [0.0, 0.0, 0.1]},
    "views": {"kind": "orbit", "count": 1, "distance": 1.3},
}


def _radiance(path) -> tuple:
    em = ET.parse(path).getroot().find("emitter")
    rgb = em.find("rgb[@name='radiance']")
    return tuple(float(v) for v in rgb.get("value").split(","))


def test_background_of_the_exported_scenes(tmp_path, capsys):
    sp = tmp_path / "s.toml"
    sp.write_bytes(tomli_w.dumps(SCENE).encode())
    assert main(["mitsuba-scene", str(sp), "--out", str(tmp_path / "a")]) == 0
    assert _radiance(tmp_path / "a" / "transmittance.xml") == (1.0, 1.0, 1.0)
    assert _radiance(tmp_path / "a" / "emission.xml") == (0.0, 0.0, 0.1)
    assert main(["mitsuba-scene", str(sp), "--out", str(tmp_path / "b"), "--background", "0.2", "0.3", "0.4"]) == 0
    for name in ("transmittance.xml", "emission.xml"):
        assert _radiance(tmp_path / "b" / name) == (0.2, 0.3, 0.4)
    assert main(["mitsuba-scene", str(sp), "--out", str(tmp_path / "c"), "--background", "0.5"]) == 0
    assert _radiance(tmp_path / "c" / "transmittance.xml") == (0.5, 0.5, 0.5)
    capsys.readouterr()
    for bad in (["1", "2"], ["nan"]):
        assert main(["mitsuba-scene", str(sp), "--out", str(tmp_path / "d"), "--background", *bad]) == 2
        err = capsys.readouterr().err
        assert "--background" in err and "Traceback" not in err
