"""``report.html``: a fit's run folder on one self-contained page.

[`write_html`][fit.html_report.write_html] reads what ``fit.report.write_report`` left in a run folder —
``metrics.json``, ``fit_tf.png``, ``fit_loss.png``, ``views/*.png`` — and writes
``report.html`` beside them: first the verdict ([`verdict`][fit.html_report.verdict]: one line, then what was
fitted to what — [`target_source`][fit.html_report.target_source] —, what the status means —
`STATUS_MEANING` —, whether λ sits at a limit of ``fit.evidence.LAM_RANGE``, how
well the ±1σ bands cover a known truth, the worst identifiable knot in words; links to
``transfer.toml`` and ``metrics.json``, the only links of the page, and the ``dvr render``
command that uses the result), then the headline figures (solver, status, iterations, times,
training and held-out PSNR/SSIM, TF errors when the truth is known, unobserved and
non-identifiable knots), the TF plot (with its ±1σ bands when the fit has an
uncertainty estimate) over the sampled histogram, the loss and held-out-PSNR curves
against time, a table of every training and held-out view (target | fit | signed error |
log error, each error with a colour bar) sortable by per-view PSNR or SSIM, and at the
bottom the command line and options that made the run, to repeat it, and the whole
``metrics.json``.

Images are embedded as base64 ``data:`` URIs and the only script is the small inline
table sorter (``dvr.io.html.SORT_JS``): the file opens offline, anywhere, on its own (the
two file links work where the page lies in its run folder). PSNR and SSIM are written by
``fit.formats.fmt_psnr`` / ``fmt_ssim`` here, in the view figures and in the docs' tables.
Size: each view figure is a lossless 990 × 270 px PNG of about 80–130 KB (+33 % as
base64), the two plots and the metrics another ~200 KB, so a run of 8 training + 4
held-out views at 128² makes a page of about 2 MB (the main job, ``scripts/main.sh``:
2.1 MB); the view figures have a fixed size, so larger images do not make the page
larger, and a run with ``--no-images`` has a page of ~200 KB.

Run folders of older versions work: every key of ``metrics.json`` is optional (a missing
one shows as "—" or leaves its section out) and missing pictures are reported as such;
``dvr report RUN`` (``fit.report_cli``) rebuilds the page of any run folder.
"""

from __future__ import annotations

import datetime
import json
import re
import shlex
from pathlib import Path

from dvr.errors import bad
from dvr.io.html import esc, figure, fmt, img, page, section, table, write_page

from .evidence import LAM_RANGE
from .formats import fmt_psnr, fmt_ssim

__all__ = ["write_html", "load_metrics", "repeat_command", "verdict", "target_source",
           "STATUS_MEANING"]

#: what each end of a fit means, for the reader (``{patience}`` and ``{stall}`` come from
#: the run's solver options)
STATUS_MEANING = {
    "converged": "the solver's stopping test passed (or the loss fell below ftol): more "
                 "iterations would not change the result",
    "stalled": "the normal end of a float32 fit: the best loss fell by less than {stall} "
               "within {patience} iterations, so the fit stopped at its best iterate (the "
               "solver's own tolerance test rarely fires at round-off)",
    "max_steps": "the iteration limit (--max-steps) was reached while the loss may still be "
                 "falling: --resume continues the fit",
    "time_budget": "the time budget (--time-budget) ran out while the loss may still be "
                   "falling: --resume continues the fit",
    "interrupted": "stopped by Ctrl-C: the best iterate so far was written; --resume "
                   "continues the fit",
}

_VIEW = re.compile(r"^(train|heldout)_(\d+)\.png$")


def load_metrics(run_dir, func: str = "write_html") -> dict:
    """``run_dir/metrics.json`` as a dict; a clear error when the folder or the file is
    missing or is not a JSON object."""
    d = Path(run_dir)
    if not d.is_dir():
        raise bad(func, "run_dir", str(d), "a run folder written by dvr fit (it does not exist "
                                          "or is not a folder)")
    f = d / "metrics.json"
    if not f.is_file():
        raise bad(func, "run_dir", str(d), "a run folder written by dvr fit (it has no metrics.json)")
    try:
        m = json.loads(f.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise bad(func, "run_dir", str(d), f"a run folder whose metrics.json is valid JSON ({e})") from None
    if not isinstance(m, dict):
        raise bad(func, "run_dir", str(d), "a run folder whose metrics.json holds a JSON object")
    return m


def _get(m, *keys):
    """``m[k0][k1]…`` or None when any level is missing or not a dict/list."""
    for k in keys:
        if isinstance(m, dict):
            m = m.get(k)
        elif isinstance(m, list) and isinstance(k, int) and -len(m) <= k < len(m):
            m = m[k]
        else:
            return None
    return m


def repeat_command(cli_options: dict, prog: str = "dvr fit", positional=("scene",)) -> str:
    """The shell command that parses to ``cli_options`` (the ``vars()`` of ``dvr fit``'s
    parsed arguments, as ``metrics.json["cli_options"]`` records them): the positional
    arguments first, then ``--flag value`` for every option that has a value, a bare
    ``--flag`` for a switch that is on (switches off and options left at None are left
    out)."""
    words = shlex.split(prog)
    for k in positional:
        if cli_options.get(k) is not None:
            words.append(str(cli_options[k]))
    for k, v in cli_options.items():
        if k in positional or v is None or v is False:
            continue
        flag = "--" + k.replace("_", "-")
        if v is True:
            words.append(flag)
        elif isinstance(v, (list, tuple)):
            words += [flag, *(str(x) for x in v)]
        else:
            words += [flag, str(v)]
    return shlex.join(words)


def _ranges(ks) -> str:
    """``[0, 1, 2, 5]`` → ``"0–2, 5"`` (knot lists)."""
    out, ks = [], sorted(int(k) for k in ks)
    for k in ks:
        if out and out[-1][1] == k - 1:
            out[-1][1] = k
        else:
            out.append([k, k])
    return ", ".join(str(a) if a == b else f"{a}–{b}" for a, b in out)


def _db(x) -> str:
    """A PSNR without its unit, for the sortable table ([`fit.report.fmt_psnr`][fit.report.fmt_psnr])."""
    return fmt_psnr(x).removesuffix(" dB")


def _views_n(n, what: str) -> str:
    """``"1 training view"`` / ``"4 training views"``."""
    return f"{fmt(n)} {what} view" + ("" if n == 1 else "s")


def target_source(m: dict) -> tuple[str, str]:
    """``(kind, sentence)``: what a run fitted to what, from its ``metrics.json``. ``kind``
    is ``"inverse crime"`` (dvr's own renders: the same renderer, rays, step and knots as
    the fit — a check of the solver, not of the model), ``"reference"`` (synthetic targets
    from the independent JAX reference at a finer step), ``"synthetic"`` (a known truth,
    renderer not recorded: a fit from Python), ``"user targets"`` (``--targets``: no
    known truth) or ``"unknown"`` (an older run folder)."""
    cli = m.get("cli_options") if isinstance(m.get("cli_options"), dict) else {}
    noise = cli.get("target_noise") or 0
    noisy = (f"with Gaussian noise σ = {fmt(noise, 3)} of the peak added" if noise
             else "noise-free")
    if m.get("targets"):
        return "user targets", (f"user targets: the images in {m['targets']} (no known truth, so "
                                "the TF error cannot be measured; the held-out views are the check)")
    if isinstance(m.get("tf_error"), dict) or (m.get("scene") and "targets" in m):
        r = cli.get("target_renderer")
        if r == "reference":
            step = cli.get("target_step")
            return "reference", ("synthetic from the reference: targets rendered by the independent "
                                 "float64 JAX renderer (dvr.verify.reference) at "
                                 + (f"step {fmt(step, 3)}" if step else "a fifth of the fit's step")
                                 + f", {noisy}, fitted by dvr")
        if r == "dvr":
            return "inverse crime", (f"synthetic inverse crime: dvr fitted its own {noisy} renders "
                                     "(the same renderer, rays and step), so a high PSNR shows "
                                     "that the solver converged, not that the model fits real "
                                     "images")
        return "synthetic", ("synthetic: targets rendered from the scene's own transfer function "
                             "(the truth is known; which renderer made them is not recorded)")
    return "unknown", "targets of unknown origin (the run folder does not record them)"


def _status_meaning(m: dict) -> str:
    st = m.get("status")
    opts = m.get("options") if isinstance(m.get("options"), dict) else {}
    text = STATUS_MEANING.get(st)
    if text is None:
        return m.get("message") or f"status {st!r} (no explanation known to this version)"
    stall = opts.get("stall_rtol")
    text = text.format(stall=f"{100 * stall:g} %" if isinstance(stall, (int, float)) else "0.1 %",
                       patience=opts.get("patience") or 10)
    msg = m.get("message")
    return text + (f" (solver: {msg})" if msg else "")


def _lam_sentence(m: dict) -> tuple[str, bool]:
    """The prior weight λ in words, and whether it sits at a limit of ``LAM_RANGE``."""
    lam = _get(m, "evidence", "lam")
    lam = _get(m, "uncertainty", "lam") if lam is None else lam
    smooth = _get(m, "problem", "smoothness")
    if lam is None:
        return (f"prior weight λ = {fmt(smooth, 3)}" if smooth is not None else "prior weight λ not recorded"), False
    lo, hi = LAM_RANGE
    if smooth not in (None, "auto"):
        return f"prior weight λ = {fmt(lam, 3)} fixed by --smoothness", False
    if lam <= lo * (1 + 1e-6):
        return (f"prior weight λ = {fmt(lam, 3)} is AT THE FLOOR of its range {fmt(lo)}…{fmt(hi)} "
                "(fit.evidence.LAM_RANGE): the evidence wants a weaker prior than allowed — the "
                "images alone pin the curve (noise-free targets leave no noise to balance it "
                "against)"), True
    if lam >= hi * (1 - 1e-6):
        return (f"prior weight λ = {fmt(lam, 3)} is AT THE CEILING of its range {fmt(lo)}…{fmt(hi)} "
                "(fit.evidence.LAM_RANGE): the prior dominates, the fitted curve is as smooth as "
                "allowed"), True
    return f"prior weight λ = {fmt(lam, 3)} from the evidence, inside its range {fmt(lo)}…{fmt(hi)}", False


def _band_sentence(m: dict) -> str:
    if not isinstance(m.get("uncertainty"), dict):
        return "no error bars (this run has no uncertainty estimate)"
    c = m.get("calibration")
    if not isinstance(c, dict):
        return ("±1σ bands not checked: no known truth to compare with" if not isinstance(m.get("tf_error"), dict)
                else "±1σ bands not checked (no identifiable knot values)")
    f1, f2 = c.get("within_1sigma"), c.get("within_2sigma")
    pct = f"{100 * f1:.0f} % within 1σ, {100 * f2:.0f} % within 2σ of the {fmt(c.get('values'))} identifiable knot values"
    if f1 < 0.5 or f2 < 0.8:
        judge = ("the bands are TOO NARROW: read them as a lower bound (the posterior is "
                 "linearised and assumes the estimated noise; model error is not in it)")
    elif f1 > 0.9:
        judge = "the bands are conservative (wider than the errors)"
    else:
        judge = "consistent with calibrated bands"
    return f"±1σ bands checked against the truth: {pct} (calibrated: 68 % / 95 %) — {judge}"


def _knot_s(m: dict, k) -> str:
    R = _get(m, "problem", "knots")
    if R is None or k is None or R < 2:
        return f"knot {fmt(k)}"
    sv = int(k) / (R - 1)
    vr = m.get("value_range")
    raw = (f", raw value {fmt(vr[0] + sv * (vr[1] - vr[0]), 4)}"
           if isinstance(vr, list) and len(vr) == 2 else "")
    return f"knot {int(k)} (s = {sv:.3f}{raw})"


def _worst_sentence(m: dict) -> str | None:
    w = _get(m, "tf_error", "worst_knot")
    if not isinstance(w, dict):
        return None
    if w.get("kappa") is None and w.get("q") is None:
        return "no identifiable knot that the images see well enough to rank"
    parts = []
    for key, name in (("kappa", "κ"), ("q", "q")):
        if w.get(key) is not None:
            parts.append(f"{name} at {_knot_s(m, w.get(key + '_knot'))} is off by "
                         f"{100 * float(w[key]):.3g} % of the truth's RMS")
    return ("worst identifiable knot: " + "; ".join(parts)
            + f" (of {fmt(w.get('knots_counted'))} knots the images see)")


def verdict(m: dict) -> list[str]:
    """The run in sentences, first the one-line verdict: ``[line, targets, ending, λ,
    bands, worst knot]`` (plain text; the worst knot only with a known truth). Every
    part comes from ``metrics.json`` ([`target_source`][fit.html_report.target_source], `STATUS_MEANING`,
    ``fit.evidence.LAM_RANGE``, ``calibration``, ``tf_error.worst_knot``)."""
    kind, src = target_source(m)
    st = m.get("status") or "—"
    lam, at_limit = _lam_sentence(m)
    bands = _band_sentence(m)
    worst = _worst_sentence(m)
    train = m.get("train") if isinstance(m.get("train"), dict) else {}
    head = {"inverse crime": "Synthetic inverse crime (dvr fitted its own renders)",
            "reference": "Synthetic targets from the independent reference",
            "synthetic": "Synthetic targets (known truth)",
            "user targets": "User targets (no known truth)",
            "unknown": "Targets of unknown origin"}[kind]
    bits = [head, f"ended {st}" + (" (the normal end)" if st in ("stalled", "converged") else ""),
            f"training PSNR {fmt_psnr(train.get('psnr'))}"]
    ho = m.get("heldout")
    bits.append(f"held-out PSNR {fmt_psnr(ho.get('psnr'))}" if isinstance(ho, dict)
                else "no held-out views")
    if isinstance(m.get("tf_error"), dict):
        bits.append(f"TF error κ {fmt(m['tf_error'].get('kappa'), 3)}, q {fmt(m['tf_error'].get('q'), 3)}")
    if at_limit:
        bits.append("λ at a limit of its range")
    c = m.get("calibration")
    if isinstance(c, dict):
        bits.append(f"bands cover the truth at {100 * c['within_1sigma']:.0f} % of knot values (68 % if calibrated)")
    elif isinstance(m.get("uncertainty"), dict):
        bits.append("bands not checked")
    out = ["; ".join(bits) + ".", "Targets: " + src + ".",
           f"Ended {st}: " + _status_meaning(m) + ".", lam[0].upper() + lam[1:] + ".",
           bands[0].upper() + bands[1:] + "."]
    if worst:
        out.append(worst[0].upper() + worst[1:] + ".")
    return out


def _verdict_html(d: Path, m: dict) -> str:
    lines = verdict(m)
    body = (f'<p class="verdict" style="font-size:17px;font-weight:600">{esc(lines[0])}</p>'
            "<ul>" + "".join(f"<li>{esc(x)}</li>" for x in lines[1:]) + "</ul>")
    files = [f'<a href="{n}">{n}</a>' for n in ("transfer.toml", "metrics.json") if (d / n).is_file()]
    if files:
        body += ("<p>Files: " + ", ".join(files) + " (the fitted transfer function, with its "
                 "one-sigma values; every number of this page).</p>")
    if m.get("scene") and (d / "transfer.toml").is_file():
        cmd = shlex.join(["dvr", "render", str(m["scene"]), "--transfer", str(d / "transfer.toml"),
                          "--out", str(d / "render")])
        body += f"<p>Next: render the scene with the fitted transfer function:</p><pre>{esc(cmd)}</pre>"
    return body


def _headline(m: dict) -> str:
    rows = []

    def add(label, value, note=""):
        if value is not None:
            rows.append((label, value, note))

    add("solver", m.get("solver"))
    if m.get("status") is not None:
        add("status", m.get("status"), _status_meaning(m))
    it = m.get("iterations")
    if it is not None:
        add("iterations", f"{it}", f"accepted steps {fmt(m.get('accepted_steps'))}, best at "
                                   f"iteration {fmt(m.get('best_iteration'))}")
    if m.get("wall_time_s") is not None or m.get("solve_time_s") is not None:
        add("time", f"{fmt(m.get('wall_time_s'), 3)} s wall",
            f"solver {fmt(m.get('solve_time_s'), 3)} s, JAX compilation {fmt(m.get('compile_time_s'), 3)} s")
    add("final loss", fmt(m.get("final_loss")) if m.get("final_loss") is not None else None,
        m.get("loss_definition") or "")
    for key, label in (("train", "training views"), ("heldout", "held-out views")):
        v = m.get(key)
        if isinstance(v, dict):
            add(f"{label}: PSNR / SSIM", f"{fmt_psnr(v.get('psnr'))} / {fmt_ssim(v.get('ssim'))}",
                f"{_views_n(v.get('views'), label.split()[0])}; alpha PSNR {fmt_psnr(v.get('psnr_alpha'))}")
    if isinstance(m.get("train"), dict) and "heldout" in m and not isinstance(m.get("heldout"), dict):
        add("held-out views", "none", "nothing checks the fit on views it did not see")
    te = m.get("tf_error")
    if isinstance(te, dict):
        worst = _worst_sentence(m)
        add("TF error κ / q", f"{fmt(te.get('kappa'), 3)} / {fmt(te.get('q'), 3)}",
            (te.get("note") or "") + (f". {worst[0].upper() + worst[1:]}" if worst else ""))
    elif "tf_error" in m:
        add("TF error", "unknown", "the true transfer function is not known (targets given as images)")
    prob = m.get("problem")
    if isinstance(prob, dict):
        add("problem", f"{fmt(prob.get('unknowns'))} unknowns, {fmt(prob.get('knots'))} knots",
            f"{_views_n(prob.get('views'), 'training')} of {fmt(_get(prob, 'image_size', 1))} × "
            f"{fmt(_get(prob, 'image_size', 0))} px, {fmt(prob.get('hit_pixels'))} of "
            f"{fmt(prob.get('pixels'))} pixels hit the volume, prior weight λ: {fmt(prob.get('smoothness'))}")
    rc = m.get("renderer_calls")
    if isinstance(rc, dict):
        add("renderer passes", ", ".join(f"{k} {v}" for k, v in rc.items()), m.get("renderer_calls_note") or "")
    un = m.get("unobserved_knots")
    if un is not None:
        add("unobserved knots", _ranges(un) or "none",
            "no training ray samples their s range: kept at the start value, shaded in the TF plot")
    unc = m.get("uncertainty")
    if isinstance(unc, dict):
        ident = unc.get("identifiable")
        unknown = unc.get("unknown")
        if not isinstance(unknown, list) and isinstance(ident, list):
            unknown = [not ok for ok in ident]
        if isinstance(unknown, list):
            bad_k = [i for i, u in enumerate(unknown) if u]
            add("not identifiable", _ranges(bad_k) or "none",
                f"knots with a value whose one-sigma exceeds it and is above the zero level "
                f"(method: {unc.get('method') or '—'}); marked × in the TF plot")
        zk, zq, zl = unc.get("zero_absorption"), unc.get("zero_emission"), unc.get("zero_level")
        if isinstance(zk, list) and isinstance(zq, list):
            kk = [i for i, z in enumerate(zk) if z]
            qq = [i for i, z in enumerate(zq) if isinstance(z, list) and all(z)]
            lev = (f"κ ≤ {fmt(zl.get('kappa'), 2)} / world unit, q ≤ {fmt(zl.get('q'), 2)}"
                   if isinstance(zl, dict) else "the zero level")
            add("indistinguishable from 0", f"κ: {_ranges(kk) or 'none'}; q: {_ranges(qq) or 'none'}",
                f"knots whose value and one-sigma are both below {lev}: a change that small "
                f"moves no pixel by more than the noise σ (fit.report.zero_levels); marked ○")
        if unc.get("sigma") is not None or unc.get("lam") is not None:
            add("noise σ / prior λ", f"{fmt(unc.get('sigma'), 3)} / {fmt(unc.get('lam'), 3)}",
                "the noise (relative to the peak) and the prior weight λ the one-sigma bands assume")
    c = m.get("calibration")
    if isinstance(c, dict):
        add("±1σ calibration", f"{100 * c['within_1sigma']:.0f} % / {100 * c['within_2sigma']:.0f} %",
            c.get("note") or "")
    add("seed / start", f"{fmt(m.get('seed'))} / {fmt(m.get('init'))}" if "seed" in m or "init" in m else None,
        f"resumed from iteration {m['resumed_from']}" if m.get("resumed_from") else "")
    return table([(a, b, c) for a, b, c in rows], ("", "value", "note"), cls="headline")


def _pictures(d: Path, m: dict) -> str:
    out = []
    unc = ("; the bands are ±1σ per knot, and the panels below draw σ per knot (log scale) "
           "with the zero level dotted; × not identifiable, ○ indistinguishable from 0"
           if isinstance(m.get("uncertainty"), dict) else "")
    truth = (" fitted (solid) and true (dashed)" if isinstance(m.get("tf_error"), dict)
             else " fitted")
    traced = any(isinstance(t, list) and len(t) > 1 and t[1] is not None for t in m.get("trace") or [])
    loss = ("Loss (log scale) and held-out PSNR against solver time" if traced else
            "Loss (log scale) against solver time" + ("" if isinstance(m.get("heldout"), dict)
                                                      else " (no held-out views)"))
    for name, caption in (
            ("fit_tf.png", "Transfer function:" + truth + " emission q per channel and absorption "
                           "κ over s (bottom axis; top axis: the volume's raw data values), over "
                           "the histogram of the s values the training rays sample (grey, log "
                           "scale); orange: unobserved knots" + unc),
            ("fit_loss.png", loss)):
        f = d / name
        out.append(figure(f.read_bytes(), caption) if f.is_file() else
                   f'<p class="note">{esc(name)} is missing from the run folder.</p>')
    return "".join(out)


def _views(d: Path, m: dict) -> str:
    files = []
    vd = d / "views"
    if vd.is_dir():
        for f in sorted(vd.iterdir()):
            mt = _VIEW.match(f.name)
            if mt:
                files.append((mt.group(1), int(mt.group(2)), f))
    if not files:
        return ('<p class="note">No per-view images in this run folder (a run with '
                '<code>--no-images</code>, or interrupted before the report).</p>')
    files.sort(key=lambda x: (x[0] != "train", x[1]))
    rows = []
    for kind, i, f in files:
        pv = _get(m, "per_view", kind, i) or {}
        p, s = pv.get("psnr"), pv.get("ssim")
        key = 1e9 if p == "inf" else p
        label = "training" if kind == "train" else "held-out"
        rows.append(((esc(label), f"{0 if kind == 'train' else 1}{i:05d}"), (str(i), i),
                     (esc(_db(p)), key), (esc(fmt_ssim(s)), s),
                     img(f.read_bytes(), f"{label} view {i}: target, fit, signed error, log error")))
    intro = ('<p class="note">Each figure: target | fit (the target\'s exposure) | signed error '
             '(fit − target)/peak with its colour bar | log₁₀ |fit − target|/peak with its colour '
             'bar (peak: the view\'s largest target RGB value). Click a column header to sort, '
             'e.g. by PSNR to find the worst view.</p>')
    return intro + table(rows, ("set", "view", "PSNR (dB)", "SSIM", "target | fit | error"),
                         sortable=True, raw=True, cls="views")


def _options(m: dict) -> str:
    out = []
    cli = m.get("cli_options")
    if isinstance(cli, dict):
        out.append("<p>To repeat this run (the same options, into the same folder; add "
                   "<code>--resume</code> to continue it instead):</p>")
        out.append(f"<pre>{esc(repeat_command(cli))}</pre>")
    argv = m.get("argv")
    if isinstance(argv, list):
        out.append(f"<p>Command line of the process that wrote the run:</p><pre>{esc(shlex.join(map(str, argv)))}</pre>")
    if isinstance(cli, dict):
        out.append("<p>Parsed options:</p>" + table([(k, fmt(v)) for k, v in cli.items()], ("option", "value")))
    if isinstance(m.get("options"), dict):
        out.append("<p>Solver options:</p>" + table([(k, fmt(v)) for k, v in m["options"].items()],
                                                   ("option", "value")))
    if not out:
        out.append('<p class="note">This run folder does not record its command line (written '
                   'by an older version of dvr fit).</p>')
    scene = m.get("scene")
    if scene:
        out.insert(0, f"<p>Scene: <code>{esc(scene)}</code>; targets: "
                      f"<code>{esc(m.get('targets') or 'rendered from the scene (synthetic)')}</code></p>")
    out.append("<details><summary>metrics.json</summary><pre>"
               + esc(json.dumps(m, indent=1)) + "</pre></details>")
    return "".join(out)


def write_html(run_dir, out=None) -> Path:
    """Write the report page of the run folder ``run_dir`` (module docstring) to ``out``
    (default ``run_dir/report.html``), atomically; returns its path."""
    d = Path(run_dir)
    m = load_metrics(d)
    path = Path(out) if out is not None else d / "report.html"
    title = f"dvr fit — {Path(m['scene']).name}" if m.get("scene") else f"dvr fit — {d.name}"
    sub = [f"run folder {d.resolve()}"]
    if m.get("solver"):
        sub.append(f"{m['solver']}, {m.get('status', '—')}")
    sub.append("page written " + datetime.datetime.now().strftime("%Y-%m-%d %H:%M"))
    body = (section("Verdict", _verdict_html(d, m), anchor="verdict")
            + section("At a glance", _headline(m), anchor="summary")
            + section("Transfer function and convergence", _pictures(d, m), anchor="plots")
            + section("Views", _views(d, m), anchor="views")
            + section("How this run was made", _options(m), anchor="options"))
    write_page(path, page(title, body, subtitle=" · ".join(sub)))
    return path
