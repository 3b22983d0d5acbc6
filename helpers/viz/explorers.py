"""Self-contained interactive explorers for the static HTML book (no kernel, no network).

Each builder returns an :class:`Explorer`: one HTML fragment (``_repr_html_``) that holds its images
(base64 PNG), its data (base64 arrays in a JSON ``<script>``) and its own script, so the figure works
in a built Jupyter Book page opened from disk, in JupyterLab (a trusted notebook) and in a standalone
page (:meth:`Explorer.page`). No CDN, no JavaScript library.

* :func:`epipolar_explorer` -- two views side by side; a click in view 1 marks the point ``x`` and draws
  its epipolar line ``l = F x`` in view 2 (ground-truth ``F`` and, optionally, an estimated one),
  clipped to the image.
* :func:`attention_explorer` -- a model's cross-view attention from view-1 patches over view-2
  patches, every layer and head; a layer x head heatmap of a per-head score selects the head, a click
  on a view-1 patch shows that head's attention over view 2 with the ground-truth target patches, the
  argmax patch and the epipolar line of the patch centre.

Conventions (CONTRIBUTING.md): pixel coordinates are OpenCV's, the centre of the top-left pixel is
``(0, 0)``, so an image of width ``W`` spans ``[-0.5, W - 0.5]``. Each view is an SVG whose
``viewBox`` is exactly that box, so SVG user coordinates *are* image pixels; a click is mapped from
the displayed size through the SVG's screen transform. Patch ``(r, c)`` of size ``p`` covers pixels
``r p .. r p + p - 1`` (rows), its centre is ``(c p + (p - 1) / 2, r p + (p - 1) / 2)``; patches are
numbered row-major, ``i = r * cols + c``.

Driving a widget without a mouse (what the book's browser check does): when the page's URL hash
contains ``explore-click=<widget id>:<x>,<y>`` (image pixels of view 1; for the attention explorer
optionally ``:<layer>,<head>`` with the model's layer and head labels), the script runs the same
handler a click at those coordinates runs, and scrolls the widget into view. Several such entries
may be joined with ``&``. Every handler writes the ``data-state`` attribute of the widget's root
element (initially ``"idle"``) as JSON, numbers rounded to 0.1 px:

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

import base64
import hashlib
import html as _html
import io
import json
import math
import re
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

__all__ = ["Explorer", "epipolar_explorer", "attention_explorer", "clip_line", "EXPLORER_CLASS"]

#: the class every explorer's root element carries (the browser check finds widgets by it)
EXPLORER_CLASS = "book-explorer"
_ID = re.compile(r"[A-Za-z][A-Za-z0-9_-]*\Z")

# colours: ground-truth line, estimated line, clicked point / source patch, argmax patch, targets
GT_COLOUR, EST_COLOUR, POINT_COLOUR, ARGMAX_COLOUR, TARGET_COLOUR = "#00e676", "#ff4081", "#ffd600", "#00e5ff", "#ffffff"


@dataclass(frozen=True, repr=False)
class Explorer:
    """An explorer's HTML fragment; displays itself in Jupyter (``_repr_html_``).

    Attributes:
        html: the fragment (a root ``<div>`` with its style, data and script inside).
        widget_id: the root element's id (the key of the ``#explore-click=`` hash).
        kind: ``"epipolar"`` or ``"attention"``.
    """

    html: str
    widget_id: str
    kind: str

    def _repr_html_(self) -> str:
        return self.html

    def __repr__(self) -> str:  # the text/plain output beside the HTML: short, not the whole fragment
        return f"<{self.kind} explorer #{self.widget_id}, {self.nbytes / 1e3:.0f} kB of HTML>"

    @property
    def nbytes(self) -> int:
        """Size of the fragment in bytes (UTF-8): what it adds to a page."""
        return len(self.html.encode("utf-8"))

    @property
    def data(self) -> dict:
        """The JSON data embedded in the fragment, parsed back (for tests and inspection)."""
        match = re.search(r'<script type="application/json" id="' + re.escape(self.widget_id)
                          + r'-data">(.*?)</script>', self.html, re.S)
        if match is None:
            raise ValueError(f"no embedded data in explorer {self.widget_id!r}")
        return json.loads(match.group(1))

    def page(self, title: str = "explorer") -> str:
        """A standalone HTML document holding only this explorer (to open it in a browser)."""
        return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{_html.escape(title)}</title>"
                f"</head><body style=\"font-family: sans-serif; max-width: 1100px; margin: 1em auto\">\n"
                f"{self.html}\n</body></html>\n")


# ----------------------------------------------------------------------------------------------
# encoding
# ----------------------------------------------------------------------------------------------

def _image_uint8(image: Any, name: str) -> np.ndarray:
    """``(H, W, 3|4)`` or ``(H, W)`` uint8 (floats are taken as [0, 1])."""
    a = np.asarray(image)
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3, 4)) or min(a.shape[:2]) < 1:
        raise ValueError(f"{name} must be an image (H, W), (H, W, 3) or (H, W, 4); got shape {a.shape}")
    if a.dtype != np.uint8:
        a = np.asarray(a, np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} has non-finite values")
        a = np.clip(np.rint(a * 255.0) if a.max() <= 1.0 else np.rint(a), 0, 255).astype(np.uint8)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    return a


def _png_base64(image: np.ndarray, max_width: int | None = None) -> str:
    """The image as a base64 PNG, downsampled (for display only) to at most ``max_width`` pixels wide."""
    from PIL import Image

    img = Image.fromarray(image)
    if max_width is not None and img.width > max_width:
        img = img.resize((int(max_width), max(1, round(img.height * max_width / img.width))), Image.LANCZOS)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _b64(array: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def _json_for_script(obj: Any) -> str:
    """JSON safe inside ``<script>``: no ``</script>``, ``<!--`` or ``&`` can appear."""
    return (json.dumps(obj, separators=(",", ":"), allow_nan=False)
            .replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026"))


def _fundamental(F: Any, name: str) -> list[float]:
    F = np.asarray(F, np.float64)
    if F.shape != (3, 3):
        raise ValueError(f"{name} must be a 3x3 fundamental matrix; got shape {F.shape}")
    if not np.all(np.isfinite(F)) or not np.any(F):
        raise ValueError(f"{name} must be finite and non-zero")
    return (F / np.linalg.norm(F)).ravel().tolist()


def _widget_id(widget_id: str | None, prefix: str, *parts: Any) -> str:
    if widget_id is None:
        h = hashlib.sha1()
        for p in parts:
            h.update(np.ascontiguousarray(p).tobytes() if isinstance(p, np.ndarray) else repr(p).encode())
        return f"{prefix}-{h.hexdigest()[:10]}"
    if not _ID.match(widget_id):
        raise ValueError(f"widget_id must start with a letter and hold only letters, digits, '-' and '_' "
                         f"(it is a key of the URL hash); got {widget_id!r}")
    return widget_id


def _hex_lut(cmap: str, n: int = 256) -> list[str]:
    from matplotlib import colormaps

    rgb = (np.asarray(colormaps[cmap](np.linspace(0, 1, n)))[:, :3] * 255).round().astype(int)
    return ["#%02x%02x%02x" % tuple(c) for c in rgb]


def clip_line(line: Sequence[float], width: int, height: int) -> tuple[float, float, float, float] | None:
    """The segment of the line ``a x + b y + c = 0`` inside the image box ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.

    Returns ``(x0, y0, x1, y1)`` with ``(x0, y0)`` the endpoint of smaller x (then smaller y), or None
    when the line misses the image or is degenerate (``a = b = 0``: the point was the epipole). The
    widgets' script computes the same (``BX.clipLine``; tested against this function).
    """
    a, b, c = (float(v) for v in line)
    n = math.hypot(a, b)
    if not n > 0 or not math.isfinite(c / n):
        return None
    a, b, c = a / n, b / n, c / n
    x0, x1, y0, y1 = -0.5, width - 0.5, -0.5, height - 0.5
    eps = 1e-9 * (width + height)
    pts = []
    if abs(b) > 1e-12:
        for x in (x0, x1):
            y = -(a * x + c) / b
            if y0 - eps <= y <= y1 + eps:
                pts.append((x, min(max(y, y0), y1)))
    if abs(a) > 1e-12:
        for y in (y0, y1):
            x = -(b * y + c) / a
            if x0 - eps <= x <= x1 + eps:
                pts.append((min(max(x, x0), x1), y))
    best, dist = None, 1e-9
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            d = math.dist(pts[i], pts[j])
            if d > dist:
                best, dist = (pts[i], pts[j]), d
    if best is None:
        return None
    p, q = sorted(best)
    return (p[0], p[1], q[0], q[1])


# ----------------------------------------------------------------------------------------------
# the script: shared core (pure functions, also run by the tests under node) + one part per kind
# ----------------------------------------------------------------------------------------------

_CORE_JS = r"""
const BX = {
  r1(v) { return Math.round(v * 10) / 10; },
  r3(v) { return Math.round(v * 1000) / 1000; },
  // entries "explore-click=<id>:<x>,<y>[:<a>,<b>]" of a URL hash, joined by '&'
  parseHash(hash, id) {
    const out = [];
    for (const part of String(hash || "").replace(/^#/, "").split("&")) {
      const m = part.match(/^explore-click=(.+)$/);
      if (!m) continue;
      const f = decodeURIComponent(m[1]).split(":");
      if (f[0] !== id || f.length < 2) continue;
      const xy = f[1].split(",").map(Number);
      if (xy.length !== 2 || !xy.every(Number.isFinite)) continue;
      const extra = f.length > 2 ? f[2].split(",").map(Number) : null;
      out.push({x: xy[0], y: xy[1], extra: extra && extra.every(Number.isFinite) ? extra : null});
    }
    return out;
  },
  // l = F x for F row-major (9 numbers)
  lineFrom(F, x, y) {
    return [F[0] * x + F[1] * y + F[2], F[3] * x + F[4] * y + F[5], F[6] * x + F[7] * y + F[8]];
  },
  // the segment of a x + b y + c = 0 inside [-0.5, W - 0.5] x [-0.5, H - 0.5], or null
  clipLine(l, W, H) {
    const n = Math.hypot(l[0], l[1]);
    if (!(n > 0) || !Number.isFinite(l[2] / n)) return null;
    const a = l[0] / n, b = l[1] / n, c = l[2] / n;
    const x0 = -0.5, x1 = W - 0.5, y0 = -0.5, y1 = H - 0.5, eps = 1e-9 * (W + H);
    const pts = [];
    if (Math.abs(b) > 1e-12) for (const x of [x0, x1]) {
      const y = -(a * x + c) / b;
      if (y >= y0 - eps && y <= y1 + eps) pts.push([x, Math.min(Math.max(y, y0), y1)]);
    }
    if (Math.abs(a) > 1e-12) for (const y of [y0, y1]) {
      const x = -(b * y + c) / a;
      if (x >= x0 - eps && x <= x1 + eps) pts.push([Math.min(Math.max(x, x0), x1), y]);
    }
    let best = null, dist = 1e-9;
    for (let i = 0; i < pts.length; i++) for (let j = i + 1; j < pts.length; j++) {
      const d = Math.hypot(pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]);
      if (d > dist) { best = [pts[i], pts[j]]; dist = d; }
    }
    if (!best) return null;
    best.sort((p, q) => p[0] - q[0] || p[1] - q[1]);
    return [best[0][0], best[0][1], best[1][0], best[1][1]];
  },
  // distance of the point (x, y) from the line l
  pointLineDistance(l, x, y) { return Math.abs(l[0] * x + l[1] * y + l[2]) / Math.hypot(l[0], l[1]); },
  // patch (row, col) holding image pixel (x, y), clamped to the grid
  patchAt(x, y, ps, rows, cols) {
    const r = Math.min(Math.max(Math.floor((y + 0.5) / ps), 0), rows - 1);
    const c = Math.min(Math.max(Math.floor((x + 0.5) / ps), 0), cols - 1);
    return [r, c];
  },
  bytes(b64) {
    const s = atob(b64), out = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
    return out;
  },
  // a click's position in the SVG's user units, i.e. image pixels (the viewBox is the image box)
  toImage(svg, evt) {
    const pt = svg.createSVGPoint();
    pt.x = evt.clientX; pt.y = evt.clientY;
    const p = pt.matrixTransform(svg.getScreenCTM().inverse());
    return [p.x, p.y];
  },
  inside(x, y, W, H) { return x >= -0.5 && x <= W - 0.5 && y >= -0.5 && y <= H - 0.5; },
  el(svg, tag, attrs) {
    const e = document.createElementNS(svg.namespaceURI, tag);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    return e;
  },
  setLine(e, seg) {
    if (!seg) { e.style.display = "none"; return; }
    e.setAttribute("x1", seg[0]); e.setAttribute("y1", seg[1]);
    e.setAttribute("x2", seg[2]); e.setAttribute("y2", seg[3]);
    e.style.display = "";
  },
  fmt(v, d) { return v === null || v === undefined ? "n/a" : Number(v).toFixed(d); },
};
"""

_EPIPOLAR_JS = r"""
const root = document.getElementById(ID);
if (root && !root.dataset.bxReady) {
  root.dataset.bxReady = "1";
  const D = JSON.parse(document.getElementById(ID + "-data").textContent);
  const $ = (s) => document.getElementById(ID + s);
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
  svg1.addEventListener("click", (evt) => {
    const p = BX.toImage(svg1, evt);
    if (BX.inside(p[0], p[1], D.W1, D.H1)) handle(p[0], p[1]);
  });
  const fromHash = () => {
    const clicks = BX.parseHash(window.location.hash, ID);
    for (const c of clicks) handle(c.x, c.y);
    if (clicks.length) root.scrollIntoView({block: "center"});
  };
  window.addEventListener("hashchange", fromHash);
  fromHash();
}
"""

_ATTENTION_JS = r"""
const root = document.getElementById(ID);
if (root && !root.dataset.bxReady) {
  root.dataset.bxReady = "1";
  const D = JSON.parse(document.getElementById(ID + "-data").textContent);
  const $ = (s) => document.getElementById(ID + s);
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
  svg1.addEventListener("click", (evt) => {
    const p = BX.toImage(svg1, evt);
    if (BX.inside(p[0], p[1], D.W1, D.H1)) handle(p[0], p[1]);
  });
  select(sel[0], sel[1]);
  const fromHash = () => {
    const clicks = BX.parseHash(window.location.hash, ID);
    for (const h of clicks) {
      if (h.extra && h.extra.length === 2) {
        const li = D.layers.indexOf(h.extra[0]), hi = D.heads.indexOf(h.extra[1]);
        if (li >= 0 && hi >= 0) select(li, hi);
      }
      handle(h.x, h.y);
    }
    if (clicks.length) root.scrollIntoView({block: "center"});
  };
  window.addEventListener("hashchange", fromHash);
  fromHash();
}
"""

_CSS = """
#{id} {{ margin: 0.6em 0 1.2em; font-size: 0.88em; line-height: 1.35; }}
#{id} .bx-title {{ font-weight: 600; margin-bottom: 0.3em; }}
#{id} .bx-views {{ display: flex; flex-wrap: wrap; gap: 10px; align-items: flex-start; }}
#{id} .bx-view {{ flex: 1 1 {basis}px; min-width: 180px; max-width: {maxw}px; margin: 0; }}
#{id} .bx-view svg {{ display: block; width: 100%; height: auto; background: #222; }}
#{id} .bx-view1 svg {{ cursor: crosshair; }}
#{id} .bx-caption {{ font-size: 0.92em; opacity: 0.85; margin-top: 2px; }}
#{id} .bx-legend {{ display: flex; flex-wrap: wrap; gap: 14px; margin-top: 4px; align-items: center; }}
#{id} .bx-legend svg {{ vertical-align: middle; }}
#{id} .bx-readout {{ margin-top: 4px; font-family: monospace; font-size: 0.95em; min-height: 2.6em; }}
#{id} .bx-heatmap {{ border-collapse: collapse; margin: 0; font-size: 0.85em; }}
#{id} .bx-heatmap td, #{id} .bx-heatmap th {{ padding: 2px 4px; text-align: center; border: 1px solid transparent; }}
#{id} .bx-cell {{ cursor: pointer; min-width: 2.6em; font-family: monospace; }}
#{id} .bx-cell.bx-selected {{ outline: 3px solid {argmax}; outline-offset: -3px; }}
#{id} .bx-side {{ flex: 0 0 auto; }}
#{id} .bx-target {{ fill: none; stroke: {target}; stroke-width: 1.5px; vector-effect: non-scaling-stroke; }}
"""


def _view_svg(wid: str, n: int, b64png: str, width: int, height: int, inner: str, pixelated: bool) -> str:
    style = ' style="image-rendering: pixelated"' if pixelated else ""
    return (f'<svg id="{wid}-svg{n}" class="bx-svg" viewBox="-0.5 -0.5 {width} {height}" '
            f'width="{width}" height="{height}" role="img" aria-label="view {n}">'
            f'<image x="-0.5" y="-0.5" width="{width}" height="{height}" preserveAspectRatio="none"{style} '
            f'href="data:image/png;base64,{b64png}"></image>{inner}</svg>')


def _swatch(colour: str, dash: str | None = None, shape: str = "line") -> str:
    """A legend sample on a dark background (the colours are chosen to show on images)."""
    if shape == "box":
        return (f'<svg width="18" height="16"><rect width="18" height="16" rx="2" fill="#444"></rect>'
                f'<rect x="3.5" y="3.5" width="11" height="9" fill="none" stroke="{colour}" stroke-width="2"></rect></svg>')
    if shape == "dot":
        return (f'<svg width="18" height="16"><rect width="18" height="16" rx="2" fill="#444"></rect>'
                f'<circle cx="9" cy="8" r="4.5" fill="none" stroke="{colour}" stroke-width="2"></circle></svg>')
    d = f' stroke-dasharray="{dash}"' if dash else ""
    return (f'<svg width="32" height="16"><rect width="32" height="16" rx="2" fill="#444"></rect>'
            f'<line x1="3" y1="8" x2="29" y2="8" stroke="{colour}" stroke-width="2.5"{d}></line></svg>')


def _script(kind_js: str, wid: str) -> str:
    return f"<script>(function () {{\nconst ID = {json.dumps(wid)};\n{_CORE_JS}\n{kind_js}\n}})();</script>"


# ----------------------------------------------------------------------------------------------
# the epipolar explorer
# ----------------------------------------------------------------------------------------------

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
    im1, im2 = _image_uint8(image1, "image1"), _image_uint8(image2, "image2")
    F = {"gt": _fundamental(F_true, "F_true"), "est": None if F_est is None else _fundamental(F_est, "F_est")}
    if len(labels) != 2:
        raise ValueError(f"labels must name the two lines (ground truth, estimate); got {labels!r}")
    if embed_width is not None and embed_width < 8:
        raise ValueError(f"embed_width must be at least 8 px; got {embed_width}")
    (h1, w1), (h2, w2) = im1.shape[:2], im2.shape[:2]
    wid = _widget_id(widget_id, "epipolar-explorer", im1, im2, F)
    pix = max(h1, w1, h2, w2) <= 256
    marker_r = max(w1, h1) / 80
    view1 = _view_svg(wid, 1, _png_base64(im1, embed_width), w1, h1,
                      f'<g id="{wid}-marker" class="bx-marker" style="display:none">'
                      f'<circle r="{marker_r:.2f}" fill="none" stroke="#000" stroke-width="4" '
                      f'vector-effect="non-scaling-stroke"></circle>'
                      f'<circle r="{marker_r:.2f}" fill="none" stroke="{POINT_COLOUR}" stroke-width="2" '
                      f'vector-effect="non-scaling-stroke"></circle></g>', pix)
    view2 = _view_svg(wid, 2, _png_base64(im2, embed_width), w2, h2,
                      f'<line id="{wid}-line-gt" class="bx-line bx-line-gt" stroke="{GT_COLOUR}" stroke-width="2.5" '
                      f'vector-effect="non-scaling-stroke" style="display:none"></line>'
                      f'<line id="{wid}-line-est" class="bx-line bx-line-est" stroke="{EST_COLOUR}" '
                      f'stroke-width="2.5" stroke-dasharray="7 5" vector-effect="non-scaling-stroke" '
                      f'style="display:none"></line>', pix)
    legend = (f'<span>{_swatch(POINT_COLOUR, shape="dot")} the clicked point x (view 1)</span>'
              f'<span>{_swatch(GT_COLOUR)} {_html.escape(labels[0])}: l = F x</span>')
    if F["est"] is not None:
        legend += f'<span>{_swatch(EST_COLOUR, "7 5")} {_html.escape(labels[1])} F</span>'
    data = {"W1": w1, "H1": h1, "W2": w2, "H2": h2, "F": F, "labels": {"gt": labels[0], "est": labels[1]}}
    css = _CSS.format(id=wid, basis=300, maxw=max(w1, w2) * 2 if pix else 10_000, argmax=ARGMAX_COLOUR,
                      target=TARGET_COLOUR)
    out = (f'<div id="{wid}" class="{EXPLORER_CLASS} epipolar-explorer" data-explorer="epipolar" '
           f'data-state="idle" data-view1-size="{w1},{h1}" data-view2-size="{w2},{h2}">'
           f"<style>{css}</style>"
           f'<div class="bx-title">{_html.escape(title)}</div>'
           f'<div class="bx-views">'
           f'<div id="{wid}-view1" class="bx-view bx-view1">{view1}<div class="bx-caption">view 1 ({w1}x{h1} px): '
           f"click a point</div></div>"
           f'<div id="{wid}-view2" class="bx-view bx-view2">{view2}<div class="bx-caption">view 2 ({w2}x{h2} px): '
           f"its epipolar line</div></div></div>"
           f'<div id="{wid}-legend" class="bx-legend">{legend}</div>'
           f'<div id="{wid}-readout" class="bx-readout">Click a point in view 1.</div>'
           f'<script type="application/json" id="{wid}-data">{_json_for_script(data)}</script>'
           f"{_script(_EPIPOLAR_JS, wid)}</div>")
    return Explorer(out, wid, "epipolar")


# ----------------------------------------------------------------------------------------------
# the attention explorer
# ----------------------------------------------------------------------------------------------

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
    im1, im2 = _image_uint8(image1, "image1"), _image_uint8(image2, "image2")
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
    Fl = None if F is None else _fundamental(F, "F")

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
    wid = _widget_id(widget_id, "attention-explorer", im1, im2, q, t, layers, heads)
    lut = _hex_lut("inferno")
    data = {"W1": int(im1.shape[1]), "H1": int(im1.shape[0]), "W2": int(im2.shape[1]), "H2": int(im2.shape[0]),
            "grid": [rows, cols], "patch_size": ps, "layers": layers, "heads": heads,
            "attention": _b64(q), "row_max": _b64(row_max.astype("<f4")), "argmax": _b64(argmax),
            "targets": [np.flatnonzero(row).tolist() for row in t], "F": Fl,
            "scores": None if s is None else [[None if not np.isfinite(v) else round(float(v), 4) for v in r] for r in s],
            "score_label": score_label, "selected": [int(li), int(hi)], "lut": lut, "alpha": alpha}

    (h1, w1), (h2, w2) = im1.shape[:2], im2.shape[:2]
    pix = max(h1, w1, h2, w2) <= 256
    view1 = _view_svg(wid, 1, _png_base64(im1), w1, h1,
                      f'<rect id="{wid}-source" class="bx-source" width="{ps}" height="{ps}" fill="none" '
                      f'stroke="{POINT_COLOUR}" stroke-width="2.5" vector-effect="non-scaling-stroke" '
                      f'style="display:none"></rect>', pix)
    view2 = _view_svg(wid, 2, _png_base64(im2), w2, h2,
                      f'<g id="{wid}-overlay" class="bx-overlay"></g><g id="{wid}-targets"></g>'
                      f'<rect id="{wid}-argmax" class="bx-argmax" width="{ps}" height="{ps}" fill="none" '
                      f'stroke="{ARGMAX_COLOUR}" stroke-width="2.5" vector-effect="non-scaling-stroke" '
                      f'style="display:none"></rect>'
                      f'<line id="{wid}-line" class="bx-line bx-line-gt" stroke="{GT_COLOUR}" stroke-width="2" '
                      f'stroke-dasharray="6 4" vector-effect="non-scaling-stroke" style="display:none"></line>', pix)

    finite = s[np.isfinite(s)] if s is not None else np.zeros(0)
    lo, hi_v = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    cmap = _hex_lut("viridis")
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
    legend = (f'<span>{_swatch(POINT_COLOUR, shape="box")} source patch (view 1)</span>'
              f'<span>{_swatch(TARGET_COLOUR, shape="box")} ground-truth target patches</span>'
              f'<span>{_swatch(ARGMAX_COLOUR, shape="box")} argmax of the attention</span>'
              + (f'<span>{_swatch(GT_COLOUR, "6 4")} epipolar line of the patch centre</span>' if Fl else "")
              + f'<span><span style="display:inline-block;width:70px;height:10px;vertical-align:middle;'
              f'background:linear-gradient(to right, {gradient})"></span> attention, 0 to the row maximum</span>')
    css = _CSS.format(id=wid, basis=220, maxw=340, argmax=ARGMAX_COLOUR, target=TARGET_COLOUR)
    out = (f'<div id="{wid}" class="{EXPLORER_CLASS} attention-explorer" data-explorer="attention" '
           f'data-state="idle" data-view1-size="{w1},{h1}" data-view2-size="{w2},{h2}" '
           f'data-grid="{rows},{cols}" data-patch-size="{ps}" data-layers="{",".join(map(str, layers))}" '
           f'data-heads="{",".join(map(str, heads))}" data-selected="{layers[li]},{heads[hi]}">'
           f"<style>{css}</style>"
           f'<div class="bx-title">{_html.escape(title)}</div>'
           f'<div class="bx-views">'
           f'<div id="{wid}-view1" class="bx-view bx-view1">{view1}<div class="bx-caption">view 1: click a '
           f"source patch</div></div>"
           f'<div id="{wid}-view2" class="bx-view bx-view2">{view2}<div class="bx-caption">view 2: the selected '
           f"head's attention</div></div>"
           f'<div class="bx-side">{heatmap}</div></div>'
           f'<div id="{wid}-legend" class="bx-legend">{legend}</div>'
           f'<div id="{wid}-readout" class="bx-readout">Click a patch in view 1.</div>'
           f'<script type="application/json" id="{wid}-data">{_json_for_script(data)}</script>'
           f"{_script(_ATTENTION_JS, wid)}</div>")
    return Explorer(out, wid, "attention")
