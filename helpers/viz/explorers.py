"""Self-contained interactive explorers for the static HTML book (no kernel, no network).

Each builder returns an :class:`helpers.viz.widgets.Explorer`: one HTML fragment (``_repr_html_``) that
holds its images (base64 PNG), its data (base64 arrays in a JSON ``<script>``) and its own script, so
the figure works in a built Jupyter Book page opened from disk, in JupyterLab (a trusted notebook) and
in a standalone page (``Explorer.page``). No CDN, no JavaScript library. The machinery they share
(encoding, the script's core, the layout, the pixel and patch conventions, driving a widget from the
URL hash) is :mod:`helpers.viz.widgets`.

* :func:`epipolar_explorer` -- two views side by side; a click in view 1 marks the point ``x`` and draws
  its epipolar line ``l = F x`` in view 2 (ground-truth ``F`` and, optionally, an estimated one),
  clipped to the image.
* :func:`attention_explorer` -- a model's cross-view attention from view-1 patches over view-2
  patches, every layer and head; a layer x head heatmap of a per-head score selects the head, a click
  on a view-1 patch shows that head's attention over view 2 with the ground-truth target patches, the
  argmax patch and the epipolar line of the patch centre.

The URL hash ``explore-click=<widget id>:<x>,<y>`` clicks view 1 (for the attention explorer
optionally ``:<layer>,<head>`` with the model's layer and head labels). Every handler writes the
``data-state`` attribute of the widget's root element (initially ``"idle"``) as JSON, numbers rounded
to 0.1 px:

* epipolar: ``{"point": [x, y], "gt": [x0, y0, x1, y1] | null, "est": [...] | null, "gap_px": d | null}``
  (``null``: the line misses the image; ``gap_px``: distance of the estimated line from the midpoint
  of the ground-truth segment);
* attention: ``{"click": [x, y], "layer": l, "head": h, "patch": i, "row": r, "col": c,
  "argmax": j, "argmax_rc": [r, c], "attention": a, "hit": bool, "targets": n, "line": [...] | null}``.

Element ids are the widget id plus a suffix (``-view1``, ``-view2``, ``-svg1``, ``-svg2``, ``-marker``,
``-line-gt``, ``-line-est``, ``-legend``, ``-readout``, ``-data``; the attention explorer adds
``-source``, ``-overlay``, ``-targets``, ``-argmax``, ``-line``, ``-heatmap`` and one
``-cell-<layer>-<head>`` per heatmap cell); the root has the classes ``book-explorer`` and
``epipolar-explorer`` / ``attention-explorer`` and ``data-explorer`` = ``"epipolar"`` / ``"attention"``.
"""

from __future__ import annotations

import html as _html
from typing import Any, Sequence

import numpy as np

from helpers.viz.widgets import (ARGMAX_COLOUR, EST_COLOUR, GT_COLOUR, POINT_COLOUR, TARGET_COLOUR, Explorer,
                                 b64_array, fundamental_for_script, hex_lut, image_uint8, make_widget_id,
                                 png_base64, swatch, view_div, view_svg, widget_html, widget_js)

__all__ = ["epipolar_explorer", "attention_explorer"]

# ----------------------------------------------------------------------------------------------
# the epipolar explorer
# ----------------------------------------------------------------------------------------------

# the epipolar explorer's script: a click draws the point's lines in view 2 and the readout
_EPIPOLAR_JS = widget_js(setup=r"""
  const svg1 = $("-svg1"), marker = $("-marker"), readout = $("-readout");
  const lines = {gt: $("-line-gt"), est: $("-line-est")};
  function handle(x, y) {
    marker.setAttribute("transform", "translate(" + x + " " + y + ")");
    marker.style.display = "";
    const state = {point: [BX.r1(x), BX.r1(y)]};
    const L = {};
    for (const key of ["gt", "est"]) {
      if (!D.F[key]) continue;
      L[key] = BX.lineFrom(D.F[key], x, y);
      const seg = BX.clipLine(L[key], D.W2, D.H2);
      BX.setLine(lines[key], seg);
      state[key] = seg ? seg.map(BX.r1) : null;
    }
    let text = "view-1 point (" + BX.fmt(x, 1) + ", " + BX.fmt(y, 1) + ") px: ";
    text += state.gt ? D.labels.gt + " line from (" + state.gt[0] + ", " + state.gt[1] + ") to ("
                       + state.gt[2] + ", " + state.gt[3] + ")" : D.labels.gt + " line misses view 2";
    if (D.F.est) {
      state.gap_px = null;
      if (state.gt && L.est) {
        const mx = (state.gt[0] + state.gt[2]) / 2, my = (state.gt[1] + state.gt[3]) / 2;
        state.gap_px = BX.r1(BX.pointLineDistance(L.est, mx, my));
        text += "; the " + D.labels.est + " line passes " + state.gap_px + " px from its midpoint";
      }
    }
    readout.textContent = text + ".";
    root.setAttribute("data-state", JSON.stringify(state));
  }
""", replay=r"""
    for (const c of clicks) handle(c.x, c.y);
""")


def epipolar_explorer(image1: Any, image2: Any, F_true: Any, F_est: Any | None = None,
                      title: str = "Click a point in view 1 to draw its epipolar line in view 2",
                      labels: tuple[str, str] = ("ground truth", "estimated"),
                      widget_id: str | None = None, embed_width: int | None = None) -> Explorer:
    """Two views side by side; a click in view 1 draws the epipolar line ``l = F x`` in view 2.

    Args:
        image1, image2: ``(H, W, 3)`` (or ``(H, W)``, ``(H, W, 4)``) uint8 or float in [0, 1]; the views.
        F_true: ``(3, 3)`` with ``x2^T F x1 = 0`` (view-1 points to view-2 lines), drawn solid green.
        F_est: an estimate of it, drawn dashed pink (optional).
        title: the line above the views. labels: legend names of the two lines.
        widget_id: the root element's id (letters, digits, ``-``, ``_``); default: derived from the data.
        embed_width: embed each image downsampled to at most this width (display only: coordinates,
            lines and the state stay in the original pixels); None embeds them at full size.

    Returns:
        An :class:`Explorer` (display it). Its root's ``data-state`` is ``"idle"`` until the first click.
    """
    im1, im2 = image_uint8(image1, "image1"), image_uint8(image2, "image2")
    F = {"gt": fundamental_for_script(F_true, "F_true"), "est": None if F_est is None else fundamental_for_script(F_est, "F_est")}
    if len(labels) != 2:
        raise ValueError(f"labels must name the two lines (ground truth, estimate); got {labels!r}")
    if embed_width is not None and embed_width < 8:
        raise ValueError(f"embed_width must be at least 8 px; got {embed_width}")
    (h1, w1), (h2, w2) = im1.shape[:2], im2.shape[:2]
    wid = make_widget_id(widget_id, "epipolar-explorer", im1, im2, F)
    pix = max(h1, w1, h2, w2) <= 256
    marker_r = max(w1, h1) / 80
    view1 = view_svg(wid, 1, png_base64(im1, embed_width), w1, h1,
                      f'<g id="{wid}-marker" class="bx-marker" style="display:none">'
                      f'<circle r="{marker_r:.2f}" fill="none" stroke="#000" stroke-width="4" '
                      f'vector-effect="non-scaling-stroke"></circle>'
                      f'<circle r="{marker_r:.2f}" fill="none" stroke="{POINT_COLOUR}" stroke-width="2" '
                      f'vector-effect="non-scaling-stroke"></circle></g>', pix)
    view2 = view_svg(wid, 2, png_base64(im2, embed_width), w2, h2,
                      f'<line id="{wid}-line-gt" class="bx-line bx-line-gt" stroke="{GT_COLOUR}" stroke-width="2.5" '
                      f'vector-effect="non-scaling-stroke" style="display:none"></line>'
                      f'<line id="{wid}-line-est" class="bx-line bx-line-est" stroke="{EST_COLOUR}" '
                      f'stroke-width="2.5" stroke-dasharray="7 5" vector-effect="non-scaling-stroke" '
                      f'style="display:none"></line>', pix)
    legend = (f'<span>{swatch(POINT_COLOUR, shape="dot")} the clicked point x (view 1)</span>'
              f'<span>{swatch(GT_COLOUR)} {_html.escape(labels[0])}: l = F x</span>')
    if F["est"] is not None:
        legend += f'<span>{swatch(EST_COLOUR, "7 5")} {_html.escape(labels[1])} F</span>'
    data = {"W1": w1, "H1": h1, "W2": w2, "H2": h2, "F": F, "labels": {"gt": labels[0], "est": labels[1]}}
    views = (view_div(wid, 1, view1, f"view 1 ({w1}x{h1} px): click a point")
             + view_div(wid, 2, view2, f"view 2 ({w2}x{h2} px): its epipolar line"))
    out = widget_html(wid, "epipolar", basis=300, maxw=max(w1, w2) * 2 if pix else 10_000, title=title, views=views,
                      legend=legend, prompt="Click a point in view 1.", data=data, kind_js=_EPIPOLAR_JS)
    return Explorer(out, wid, "epipolar")


# ----------------------------------------------------------------------------------------------
# the attention explorer
# ----------------------------------------------------------------------------------------------

# the attention explorer's script: a heatmap cell selects the head, a click shows its attention row
_ATTENTION_JS = widget_js(setup=r"""
  const Q = BX.bytes(D.attention), S = new Float32Array(BX.bytes(D.row_max).buffer);
  const A = new Uint16Array(BX.bytes(D.argmax).buffer);
  const [rows, cols] = D.grid, ps = D.patch_size, P1 = rows * cols, P2 = rows * cols, NH = D.heads.length;
  const svg1 = $("-svg1"), svg2 = $("-svg2"), readout = $("-readout");
  const overlay = $("-overlay"), targets = $("-targets"), argmaxBox = $("-argmax"), source = $("-source");
  const line = $("-line");
  const cells = [];
  for (let j = 0; j < P2; j++) {
    const r = Math.floor(j / cols), c = j % cols;
    const e = BX.el(svg2, "rect", {x: c * ps - 0.5, y: r * ps - 0.5, width: ps, height: ps, "fill-opacity": 0});
    overlay.appendChild(e);
    cells.push(e);
  }
  let sel = D.selected.slice(), clicked = null;
  function select(li, hi) {
    const old = $("-cell-" + D.layers[sel[0]] + "-" + D.heads[sel[1]]);
    if (old) old.classList.remove("bx-selected");
    sel = [li, hi];
    const cell = $("-cell-" + D.layers[li] + "-" + D.heads[hi]);
    if (cell) cell.classList.add("bx-selected");
    root.setAttribute("data-selected", D.layers[li] + "," + D.heads[hi]);
    $("-selection").textContent = "layer " + D.layers[li] + ", head " + D.heads[hi]
      + (D.scores ? " (" + D.score_label + " " + BX.fmt(D.scores[li][hi], 3) + ")" : "");
    if (clicked) handle(clicked[0], clicked[1]);
  }
  function box(parent, j, cls) {
    const r = Math.floor(j / cols), c = j % cols;
    parent.appendChild(BX.el(svg2, "rect", {x: c * ps - 0.5, y: r * ps - 0.5, width: ps, height: ps, "class": cls}));
  }
  function handle(x, y) {
    clicked = [x, y];
    const [r, c] = BX.patchAt(x, y, ps, rows, cols), i = r * cols + c;
    const k = sel[0] * NH + sel[1], base = (k * P1 + i) * P2, rowMax = S[k * P1 + i];
    for (let j = 0; j < P2; j++) {
      const t = Q[base + j] / 255;
      cells[j].setAttribute("fill", D.lut[Q[base + j]]);
      cells[j].setAttribute("fill-opacity", (D.alpha * t).toFixed(3));
    }
    source.setAttribute("x", c * ps - 0.5); source.setAttribute("y", r * ps - 0.5);
    source.style.display = "";
    targets.replaceChildren();
    for (const j of D.targets[i]) box(targets, j, "bx-target");
    const am = A[k * P1 + i];
    argmaxBox.setAttribute("x", (am % cols) * ps - 0.5); argmaxBox.setAttribute("y", Math.floor(am / cols) * ps - 0.5);
    argmaxBox.style.display = "";
    const hit = D.targets[i].indexOf(am) >= 0;
    const state = {click: [BX.r1(x), BX.r1(y)], layer: D.layers[sel[0]], head: D.heads[sel[1]], patch: i,
                   row: r, col: c, argmax: am, argmax_rc: [Math.floor(am / cols), am % cols],
                   attention: BX.r3(Q[base + am] / 255 * rowMax), hit: hit, targets: D.targets[i].length};
    if (D.F) {
      const seg = BX.clipLine(BX.lineFrom(D.F, c * ps + (ps - 1) / 2, r * ps + (ps - 1) / 2), D.W2, D.H2);
      BX.setLine(line, seg);
      state.line = seg ? seg.map(BX.r1) : null;
    }
    readout.textContent = "layer " + state.layer + ", head " + state.head + ": source patch (" + r + ", " + c
      + ") attends most to patch (" + state.argmax_rc[0] + ", " + state.argmax_rc[1] + ") with weight "
      + BX.fmt(state.attention, 3) + "; " + (state.targets ? (hit ? "a hit: " : "a miss: ") + state.targets
      + " ground-truth target patch" + (state.targets > 1 ? "es" : "") : "no visible match, not scored") + ".";
    root.setAttribute("data-state", JSON.stringify(state));
  }
  for (let li = 0; li < D.layers.length; li++) for (let hi = 0; hi < NH; hi++) {
    const cell = $("-cell-" + D.layers[li] + "-" + D.heads[hi]);
    cell.addEventListener("click", () => select(li, hi));
    cell.addEventListener("keydown", (e) => { if (e.key === "Enter" || e.key === " ") { e.preventDefault(); select(li, hi); } });
  }
""", replay=r"""
    for (const h of clicks) {
      if (h.extra && h.extra.length === 2) {
        const li = D.layers.indexOf(h.extra[0]), hi = D.heads.indexOf(h.extra[1]);
        if (li >= 0 && hi >= 0) select(li, hi);
      }
      handle(h.x, h.y);
    }
""", before_hash=r"""
  select(sel[0], sel[1]);
""")


def attention_explorer(image1: Any, image2: Any, attention: Any, grid: Sequence[int], patch_size: int,
                       layers: Sequence[int], heads: Sequence[int], gt_targets: Any, F: Any | None = None,
                       scores: Any | None = None, score_label: str = "score",
                       title: str = "Pick a head in the table, then click a patch in view 1",
                       selected: tuple[int, int] | None = None, widget_id: str | None = None,
                       alpha: float = 0.8, max_bytes: int = 4_000_000) -> Explorer:
    """A model's cross-view attention, view-1 source patches over view-2 patches, every layer and head.

    Args:
        image1, image2: the two views, ``(H, W, 3)`` uint8 (or float in [0, 1]), at least
            ``grid * patch_size`` pixels in each direction.
        attention: ``(layers, heads, P1, P2)`` post-softmax (non-negative) attention of each view-1
            patch over the view-2 patches, ``P1 = P2 = grid[0] * grid[1]`` (row-major patches).
            Embedded as uint8 per attention row (``round(255 a / max_j a)``, with the row's maximum as
            float32) and the exact argmax per row (uint16): ~``layers * heads * P1 * P2 * 4 / 3`` bytes.
        grid: ``(rows, cols)`` of the patch grid (both views). patch_size: pixels per patch side.
        layers, heads: the labels of the attention's first two axes (the model's layer and head indices).
        gt_targets: bool ``(P1, P2)``: source patch i's ground-truth match falls in target patch j
            (:func:`helpers.data.patch_correspondences`), outlined in white.
        F: ``(3, 3)`` with ``x2^T F x1 = 0``: draws the epipolar line of the source patch's centre.
        scores: ``(layers, heads)`` per-head score for the heatmap (e.g. QK accuracy; NaN allowed).
        score_label: its name. title: the line above the widget.
        selected: ``(layer, head)`` labels selected at load; default the head with the highest score.
        widget_id: the root element's id; default derived from the data. alpha: overlay opacity at
            the row's maximum. max_bytes: refuse to embed more than this (pass fewer layers or heads).

    Returns:
        An :class:`Explorer`. Its root's ``data-state`` is ``"idle"`` until the first click on a patch.
    """
    im1, im2 = image_uint8(image1, "image1"), image_uint8(image2, "image2")
    if len(grid) != 2 or min(int(g) for g in grid) < 1:
        raise ValueError(f"grid must be (rows, cols) of positive ints; got {grid!r}")
    rows, cols = int(grid[0]), int(grid[1])
    ps = int(patch_size)
    if ps < 1:
        raise ValueError(f"patch_size must be positive; got {patch_size}")
    P = rows * cols
    for name, im in (("image1", im1), ("image2", im2)):
        if im.shape[0] < rows * ps or im.shape[1] < cols * ps:
            raise ValueError(f"{name} is {im.shape[1]}x{im.shape[0]} px, smaller than the {rows}x{cols} grid "
                             f"of {ps} px patches ({cols * ps}x{rows * ps} px)")
    a = np.asarray(attention)
    if a.ndim != 4:
        raise ValueError(f"attention must be (layers, heads, P1, P2); got shape {a.shape}")
    nl, nh, p1, p2 = a.shape
    if p1 != P or p2 != P:
        raise ValueError(f"attention is (layers, heads, P1, P2) = {a.shape}, but grid {rows}x{cols} has "
                         f"P = grid[0] * grid[1] = {P} patches per view: P1 and P2 must both be {P}")
    layers, heads = [int(v) for v in layers], [int(v) for v in heads]
    if len(layers) != nl or len(heads) != nh:
        raise ValueError(f"attention has {nl} layers and {nh} heads, but {len(layers)} layer labels and "
                         f"{len(heads)} head labels were given")
    if len(set(layers)) != nl or len(set(heads)) != nh:
        raise ValueError(f"layer and head labels must be distinct; got layers {layers}, heads {heads}")
    est = nl * nh * P * (P + 2 + 4) * 4 // 3 + 40_000 + (im1.size + im2.size) * 2
    if est > max_bytes:
        raise ValueError(f"{nl} layers x {nh} heads x {P} x {P} attention would embed ~{est / 1e6:.1f} MB "
                         f"(max_bytes={max_bytes / 1e6:.1f} MB): pass fewer layers or heads")
    a = np.asarray(a, np.float64)
    if not np.all(np.isfinite(a)) or a.min() < 0:
        raise ValueError("attention must be finite and non-negative (post-softmax weights)")
    t = np.asarray(gt_targets)
    if t.shape != (P, P):
        raise ValueError(f"gt_targets must be bool (P1, P2) = ({P}, {P}); got shape {t.shape}")
    t = t.astype(bool)
    s = None
    if scores is not None:
        s = np.asarray(scores, np.float64)
        if s.shape != (nl, nh):
            raise ValueError(f"scores must be (layers, heads) = ({nl}, {nh}); got shape {s.shape}")
    if not 0 < alpha <= 1:
        raise ValueError(f"alpha must be in (0, 1]; got {alpha}")
    Fl = None if F is None else fundamental_for_script(F, "F")

    row_max = a.max(-1)
    safe = np.where(row_max > 0, row_max, 1.0)
    q = np.rint(a / safe[..., None] * 255.0).astype(np.uint8)
    argmax = a.argmax(-1).astype("<u2")
    if selected is None:
        if s is not None and np.isfinite(s).any():
            li, hi = np.unravel_index(int(np.nanargmax(s)), s.shape)
        else:
            li, hi = 0, 0
    else:
        if selected[0] not in layers or selected[1] not in heads:
            raise ValueError(f"selected {selected!r} is not a (layer, head) of layers {layers}, heads {heads}")
        li, hi = layers.index(int(selected[0])), heads.index(int(selected[1]))
    wid = make_widget_id(widget_id, "attention-explorer", im1, im2, q, t, layers, heads)
    lut = hex_lut("inferno")
    (h1, w1), (h2, w2) = im1.shape[:2], im2.shape[:2]
    data = {"W1": w1, "H1": h1, "W2": w2, "H2": h2,
            "grid": [rows, cols], "patch_size": ps, "layers": layers, "heads": heads,
            "attention": b64_array(q), "row_max": b64_array(row_max.astype("<f4")), "argmax": b64_array(argmax),
            "targets": [np.flatnonzero(row).tolist() for row in t], "F": Fl,
            "scores": None if s is None else [[None if not np.isfinite(v) else round(float(v), 4) for v in r] for r in s],
            "score_label": score_label, "selected": [int(li), int(hi)], "lut": lut, "alpha": alpha}

    pix = max(h1, w1, h2, w2) <= 256
    view1 = view_svg(wid, 1, png_base64(im1), w1, h1,
                      f'<rect id="{wid}-source" class="bx-source" width="{ps}" height="{ps}" fill="none" '
                      f'stroke="{POINT_COLOUR}" stroke-width="2.5" vector-effect="non-scaling-stroke" '
                      f'style="display:none"></rect>', pix)
    view2 = view_svg(wid, 2, png_base64(im2), w2, h2,
                      f'<g id="{wid}-overlay" class="bx-overlay"></g><g id="{wid}-targets"></g>'
                      f'<rect id="{wid}-argmax" class="bx-argmax" width="{ps}" height="{ps}" fill="none" '
                      f'stroke="{ARGMAX_COLOUR}" stroke-width="2.5" vector-effect="non-scaling-stroke" '
                      f'style="display:none"></rect>'
                      f'<line id="{wid}-line" class="bx-line bx-line-gt" stroke="{GT_COLOUR}" stroke-width="2" '
                      f'stroke-dasharray="6 4" vector-effect="non-scaling-stroke" style="display:none"></line>', pix)

    finite = s[np.isfinite(s)] if s is not None else np.zeros(0)
    lo, hi_v = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    cmap = hex_lut("viridis")
    head_row = "".join(f"<th>{h}</th>" for h in heads)
    body = []
    for i, layer in enumerate(layers):
        tds = []
        for j, head in enumerate(heads):
            v = None if s is None else s[i, j]
            if v is None or not np.isfinite(v):
                bg, fg, text = "#777777", "#ffffff", "n/a" if v is not None else f"{layer}.{head}"
            else:
                u = 0.5 if hi_v == lo else (v - lo) / (hi_v - lo)
                bg = cmap[int(round(u * 255))]
                fg = "#000000" if u > 0.6 else "#ffffff"
                text = f"{v:.2f}"
            tds.append(f'<td id="{wid}-cell-{layer}-{head}" class="bx-cell" data-layer="{layer}" data-head="{head}" '
                       f'tabindex="0" role="button" style="background:{bg};color:{fg}" '
                       f'title="layer {layer}, head {head}">{text}</td>')
        body.append(f"<tr><th>{layer}</th>{''.join(tds)}</tr>")
    heatmap = (f'<table id="{wid}-heatmap" class="bx-heatmap"><caption style="caption-side: top; text-align: left">'
               f"{_html.escape(score_label)}: rows layers, columns heads</caption>"
               f"<tr><th></th>{head_row}</tr>{''.join(body)}</table>"
               f'<div id="{wid}-selection" class="bx-caption"></div>')
    gradient = ", ".join(lut[k] for k in range(0, 256, 32)) + ", " + lut[255]
    legend = (f'<span>{swatch(POINT_COLOUR, shape="box")} source patch (view 1)</span>'
              f'<span>{swatch(TARGET_COLOUR, shape="box")} ground-truth target patches</span>'
              f'<span>{swatch(ARGMAX_COLOUR, shape="box")} argmax of the attention</span>'
              + (f'<span>{swatch(GT_COLOUR, "6 4")} epipolar line of the patch centre</span>' if Fl else "")
              + f'<span><span style="display:inline-block;width:70px;height:10px;vertical-align:middle;'
              f'background:linear-gradient(to right, {gradient})"></span> attention, 0 to the row maximum</span>')
    views = (view_div(wid, 1, view1, "view 1: click a source patch")
             + view_div(wid, 2, view2, "view 2: the selected head's attention")
             + f'<div class="bx-side">{heatmap}</div>')
    root_attrs = (f' data-grid="{rows},{cols}" data-patch-size="{ps}" data-layers="{",".join(map(str, layers))}" '
                  f'data-heads="{",".join(map(str, heads))}" data-selected="{layers[li]},{heads[hi]}"')
    out = widget_html(wid, "attention", basis=220, maxw=340, title=title, views=views, legend=legend,
                      prompt="Click a patch in view 1.", data=data, kind_js=_ATTENTION_JS, root_attrs=root_attrs)
    return Explorer(out, wid, "attention")
