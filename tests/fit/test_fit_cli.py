"""``dvr fit``: a synthetic run writes the whole report, and its targets can be fitted
again as given images."""

from __future__ import annotations

import json

from fit import cli as fit_cli

def test_cli_synthetic_then_targets(tmp_path, cli_args, scene_file):
    sp = scene_file
    out = tmp_path / "syn"
    assert fit_cli.run(cli_args(sp, out, heldout=2, max_steps=60)) == 0
    for f in ("transfer.toml", "metrics.json", "fit_tf.png", "fit_loss.png", "checkpoint.npz",
              "views/train_000.png", "views/heldout_001.png", "fitted/view_003.exr",
              "targets/view_000.exr"):
        assert (out / f).is_file(), f
    m = json.loads((out / "metrics.json").read_text())
    assert m["tf_error"]["kappa"] < 1e-3 and m["heldout"]["psnr"] > 60 and m["train"]["ssim"] > 0.999
    assert {"forward", "adjoint", "jvp", "jacobian"} <= set(m["renderer_calls"]) <= {
        "forward", "adjoint", "jvp", "jacobian", "calibration_jacobian"}
    assert len(m["trace"]) == m["iterations"]
    # refit from the written targets: the scene TF is only a start point now
    out2 = tmp_path / "tg"
    assert fit_cli.run(cli_args(sp, out2, targets=out / "targets", init="scene", max_steps=3,
                             no_images=True)) == 0
    m2 = json.loads((out2 / "metrics.json").read_text())
    assert m2["tf_error"] is None and m2["problem"]["views"] == 2 and m2["heldout"]["views"] == 2
    assert m2["heldout"]["psnr"] > 60  # started at the truth


