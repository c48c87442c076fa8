"""``report.html``: a fit's run folder on one self-contained page.

:func:`write_html` reads what ``fit.report.write_report`` left in a run folder —
``metrics.json``, ``fit_tf.png``, ``fit_loss.png``, ``views/*.png`` — and writes
``report.html`` beside them: the headline figures (solver, status, iterations, times,
training and held-out PSNR/SSIM, TF errors when the truth is known, unobserved and
non-identifiable knots), the TF plot (with its ±1σ bands when the fit has an
uncertainty estimate) over the sampled histogram, the loss and held-out-PSNR curves
against time, a table of every training and held-out view (target | fit | signed error |
log error, each error with a colour bar) sortable by per-view PSNR or SSIM, and at the
bottom the command line and options that made the run, to repeat it, and the whole
``metrics.json``.

Images are embedded as base64 ``data:`` URIs and the only script is the small inline
table sorter (``dvr.io.html.SORT_JS``): the file opens offline, anywhere, on its own.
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

__all__ = ["write_html", "load_metrics", "repeat_command"]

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
    return "—" if x is None else ("∞" if x == "inf" else f"{float(x):.2f}")


def _headline(m: dict) -> str:
    rows = []

    def add(label, value, note=""):
        if value is not None:
            rows.append((label, value, note))

    add("solver", m.get("solver"))
    add("status", m.get("status"), m.get("message") or "")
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
            add(f"{label}: PSNR / SSIM", f"{_db(v.get('psnr'))} dB / {fmt(v.get('ssim'), 6)}",
                f"{fmt(v.get('views'))} views; alpha PSNR {_db(v.get('psnr_alpha'))} dB")
    te = m.get("tf_error")
    if isinstance(te, dict):
        worst = te.get("worst_knot")
        add("TF error κ / q", f"{fmt(te.get('kappa'), 3)} / {fmt(te.get('q'), 3)}",
            (te.get("note") or "") + (f" (worst knot: {fmt(worst, 3)})" if worst is not None else ""))
    elif "tf_error" in m:
        add("TF error", "unknown", "the true transfer function is not known (targets given as images)")
    prob = m.get("problem")
    if isinstance(prob, dict):
        add("problem", f"{fmt(prob.get('unknowns'))} unknowns, {fmt(prob.get('knots'))} knots",
            f"{fmt(prob.get('views'))} training views of {fmt(_get(prob, 'image_size', 1))} × "
            f"{fmt(_get(prob, 'image_size', 0))} px, {fmt(prob.get('hit_pixels'))} of "
            f"{fmt(prob.get('pixels'))} pixels hit the volume, smoothness {fmt(prob.get('smoothness'))}")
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
        if isinstance(ident, list):
            bad_k = [i for i, ok in enumerate(ident) if not ok]
            add("not identifiable", _ranges(bad_k) or "none",
                f"knots whose one-sigma is unbounded or too large to tell (method: "
                f"{unc.get('method') or '—'}); marked × in the TF plot")
        if unc.get("sigma") is not None or unc.get("lam") is not None:
            add("noise σ / prior λ", f"{fmt(unc.get('sigma'), 3)} / {fmt(unc.get('lam'), 3)}",
                "the noise (relative to the peak) and the prior weight the one-sigma bands assume")
    add("seed / start", f"{fmt(m.get('seed'))} / {fmt(m.get('init'))}" if "seed" in m or "init" in m else None,
        f"resumed from iteration {m['resumed_from']}" if m.get("resumed_from") else "")
    return table([(a, b, c) for a, b, c in rows], ("", "value", "note"), cls="headline")


def _pictures(d: Path, m: dict) -> str:
    out = []
    unc = "; the bands are ±1σ per knot" if isinstance(m.get("uncertainty"), dict) else ""
    for name, caption in (
            ("fit_tf.png", "Transfer function: fitted (solid) and, when known, true (dashed) emission q "
                           "per channel and absorption κ over s, over the histogram of the s values the "
                           "training rays sample (grey, log scale); orange: unobserved knots" + unc),
            ("fit_loss.png", "Loss (log scale) and held-out PSNR against solver time")):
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
                     (esc(_db(p)), key), (esc(fmt(s, 6)), s),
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
    body = (section("At a glance", _headline(m), anchor="summary")
            + section("Transfer function and convergence", _pictures(d, m), anchor="plots")
            + section("Views", _views(d, m), anchor="views")
            + section("How this run was made", _options(m), anchor="options"))
    write_page(path, page(title, body, subtitle=" · ".join(sub)))
    return path
