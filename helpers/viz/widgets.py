"""The machinery shared by the book's click-to-explore widgets (:mod:`helpers.viz.explorers`): the
:class:`Explorer` fragment, the encoding of images and data into it, the script's core (``BX``, pure
functions, also run by the tests under node), the page layout (CSS, one SVG per view, the legend) and
the skeleton of a widget's script. No kernel, no network, no JavaScript library.

Conventions (CONTRIBUTING.md): pixel coordinates are OpenCV's, the centre of the top-left pixel is
``(0, 0)``, so an image of width ``W`` spans ``[-0.5, W - 0.5]``. Each view is an SVG whose
``viewBox`` is exactly that box, so SVG user coordinates *are* image pixels; a click is mapped from
the displayed size through the SVG's screen transform. Patch ``(r, c)`` of size ``p`` covers pixels
``r p .. r p + p - 1`` (rows), its centre is ``(c p + (p - 1) / 2, r p + (p - 1) / 2)``; patches are
numbered row-major, ``i = r * cols + c``.

Driving a widget without a mouse (what the book's browser check does): when the page's URL hash
contains ``explore-click=<widget id>:<x>,<y>`` (image pixels of view 1, optionally ``:<a>,<b>``, e.g.
the attention explorer's layer and head), the script runs the same handler a click at those
coordinates runs (:func:`widget_js`), and scrolls the widget into view. Several such entries may be
joined with ``&``. Every handler writes the ``data-state`` attribute of the widget's root element
(initially ``"idle"``) as JSON.

Element ids are the widget id plus a suffix (``-view1``, ``-view2``, ``-svg1``, ``-svg2``, ``-legend``,
``-readout``, ``-data``, and each widget's own); the root has the classes ``book-explorer`` and
``<kind>-explorer`` and ``data-explorer`` = ``"<kind>"`` (:func:`widget_html`).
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

__all__ = ["Explorer", "EXPLORER_CLASS", "clip_line", "CORE_JS", "CSS", "GT_COLOUR", "EST_COLOUR", "POINT_COLOUR",
           "ARGMAX_COLOUR", "TARGET_COLOUR", "image_uint8", "png_base64", "b64_array", "json_for_script",
           "fundamental_for_script", "make_widget_id", "hex_lut", "view_svg", "swatch", "view_div", "widget_js",
           "widget_script", "widget_html"]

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

def image_uint8(image: Any, name: str) -> np.ndarray:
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


def png_base64(image: np.ndarray, max_width: int | None = None) -> str:
    """The image as a base64 PNG, downsampled (for display only) to at most ``max_width`` pixels wide."""
    from PIL import Image

    img = Image.fromarray(image)
    if max_width is not None and img.width > max_width:
        img = img.resize((int(max_width), max(1, round(img.height * max_width / img.width))), Image.LANCZOS)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def b64_array(array: np.ndarray) -> str:
    """The array's bytes (C order, its own dtype) as base64: the script decodes them with ``BX.bytes``."""
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def json_for_script(obj: Any) -> str:
    """JSON safe inside ``<script>``: no ``</script>``, ``<!--`` or ``&`` can appear."""
    return (json.dumps(obj, separators=(",", ":"), allow_nan=False)
            .replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026"))


def fundamental_for_script(F: Any, name: str) -> list[float]:
    """``F (3, 3)`` checked (finite, non-zero), scaled to unit Frobenius norm, row-major (9 numbers)."""
    F = np.asarray(F, np.float64)
    if F.shape != (3, 3):
        raise ValueError(f"{name} must be a 3x3 fundamental matrix; got shape {F.shape}")
    if not np.all(np.isfinite(F)) or not np.any(F):
        raise ValueError(f"{name} must be finite and non-zero")
    return (F / np.linalg.norm(F)).ravel().tolist()


def make_widget_id(widget_id: str | None, prefix: str, *parts: Any) -> str:
    """``widget_id`` checked (it is a key of the URL hash), or ``<prefix>-<hash of parts>`` when None."""
    if widget_id is None:
        h = hashlib.sha1()
        for p in parts:
            h.update(np.ascontiguousarray(p).tobytes() if isinstance(p, np.ndarray) else repr(p).encode())
        return f"{prefix}-{h.hexdigest()[:10]}"
    if not _ID.match(widget_id):
        raise ValueError(f"widget_id must start with a letter and hold only letters, digits, '-' and '_' "
                         f"(it is a key of the URL hash); got {widget_id!r}")
    return widget_id


def hex_lut(cmap: str, n: int = 256) -> list[str]:
    """A matplotlib colour map as ``n`` ``#rrggbb`` strings."""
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
# the script: shared core (pure functions, also run by the tests under node)
# ----------------------------------------------------------------------------------------------

#: the script's core ``BX``: pure functions every widget kind's script calls
CORE_JS = r"""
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

#: the widgets' style, scoped to the root ``{id}``: ``{basis}``/``{maxw}`` size the views
CSS = """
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


def view_svg(wid: str, n: int, b64png: str, width: int, height: int, inner: str, pixelated: bool) -> str:
    """View ``n`` as an SVG whose user units are its image pixels, the image under ``inner`` (overlays)."""
    style = ' style="image-rendering: pixelated"' if pixelated else ""
    return (f'<svg id="{wid}-svg{n}" class="bx-svg" viewBox="-0.5 -0.5 {width} {height}" '
            f'width="{width}" height="{height}" role="img" aria-label="view {n}">'
            f'<image x="-0.5" y="-0.5" width="{width}" height="{height}" preserveAspectRatio="none"{style} '
            f'href="data:image/png;base64,{b64png}"></image>{inner}</svg>')


def swatch(colour: str, dash: str | None = None, shape: str = "line") -> str:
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


# ----------------------------------------------------------------------------------------------
# a widget: its script and its page
# ----------------------------------------------------------------------------------------------

# Every widget's script opens and closes the same way (the parts of :func:`widget_js`): it runs once
# per root (a re-displayed output runs the fragment again), clicks in view 1 inside the image go to
# ``handle(x, y)``, and the URL hash's clicks are replayed at load and on every change.
_JS_OPEN = r"""
const root = document.getElementById(ID);
if (root && !root.dataset.bxReady) {
  root.dataset.bxReady = "1";
  const D = JSON.parse(document.getElementById(ID + "-data").textContent);
  const $ = (s) => document.getElementById(ID + s);
"""
_JS_CLICK = r"""  svg1.addEventListener("click", (evt) => {
    const p = BX.toImage(svg1, evt);
    if (BX.inside(p[0], p[1], D.W1, D.H1)) handle(p[0], p[1]);
  });
"""
_JS_HASH_OPEN = r"""  const fromHash = () => {
    const clicks = BX.parseHash(window.location.hash, ID);
"""
_JS_CLOSE = r"""    if (clicks.length) root.scrollIntoView({block: "center"});
  };
  window.addEventListener("hashchange", fromHash);
  fromHash();
}
"""


def widget_js(setup: str, replay: str, before_hash: str = "") -> str:
    """A widget kind's script (run by :func:`widget_script` after the core ``BX``).

    Args:
        setup: the lines that define ``svg1`` (view 1's SVG) and ``handle(x, y)`` (a click at image
            pixel ``(x, y)`` of view 1); ``root``, ``D`` (the embedded data) and ``$`` (the element of
            id ``ID + suffix``) are defined before them.
        replay: the lines that replay ``clicks`` (``BX.parseHash``'s entries) of the URL hash.
        before_hash: lines run after clicks are wired, before the hash is read (e.g. an initial selection).

    Each part's leading newline is dropped (its lines may start below the opening quotes).
    """
    setup, replay, before_hash = (js.removeprefix("\n") for js in (setup, replay, before_hash))
    return _JS_OPEN + setup + _JS_CLICK + before_hash + _JS_HASH_OPEN + replay + _JS_CLOSE


def widget_script(kind_js: str, wid: str) -> str:
    """The ``<script>`` of widget ``wid``: the core ``BX`` and the kind's script, scoped to the widget."""
    return f"<script>(function () {{\nconst ID = {json.dumps(wid)};\n{CORE_JS}\n{kind_js}\n}})();</script>"


def view_div(wid: str, n: int, svg: str, caption: str) -> str:
    """View ``n``'s SVG (:func:`view_svg`) with its caption below."""
    return (f'<div id="{wid}-view{n}" class="bx-view bx-view{n}">{svg}<div class="bx-caption">{caption}</div>'
            f"</div>")


def widget_html(wid: str, kind: str, *, basis: int, maxw: int, title: str, views: str, legend: str, prompt: str,
                data: dict, kind_js: str, root_attrs: str = "") -> str:
    """A widget's whole fragment: the root ``<div>`` (classes, ``data-state="idle"``, the views' sizes
    ``data["W1"], data["H1"]`` / ``data["W2"], data["H2"]`` and ``root_attrs``), its style (:data:`CSS`:
    a view's flex ``basis`` and ``maxw``, px), title, views, legend, readout (showing ``prompt`` until the
    first click), embedded ``data`` and script."""
    css = CSS.format(id=wid, basis=basis, maxw=maxw, argmax=ARGMAX_COLOUR, target=TARGET_COLOUR)
    return (f'<div id="{wid}" class="{EXPLORER_CLASS} {kind}-explorer" data-explorer="{kind}" '
            f'data-state="idle" data-view1-size="{data["W1"]},{data["H1"]}" '
            f'data-view2-size="{data["W2"]},{data["H2"]}"{root_attrs}>'
            f"<style>{css}</style>"
            f'<div class="bx-title">{_html.escape(title)}</div>'
            f'<div class="bx-views">{views}</div>'
            f'<div id="{wid}-legend" class="bx-legend">{legend}</div>'
            f'<div id="{wid}-readout" class="bx-readout">{prompt}</div>'
            f'<script type="application/json" id="{wid}-data">{json_for_script(data)}</script>'
            f"{widget_script(kind_js, wid)}</div>")
