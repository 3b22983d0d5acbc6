"""helpers.viz.explorers: the HTML is self-contained, its data decodes back to the inputs, it stays small,
bad shapes are refused with a clear message (the script's core: tests/test_widgets.py)."""

from __future__ import annotations

import base64
import io
import re
from html.parser import HTMLParser

import numpy as np
import pytest

from helpers.viz import explorers as X
from helpers.viz import widgets as W

RECTIFIED_F = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def images(h=48, w=64, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.random((2, h, w, 3)) * 255).astype(np.uint8)


def attention_inputs(layers=2, heads=3, grid=(4, 5), seed=0):
    rng = np.random.default_rng(seed)
    P = grid[0] * grid[1]
    a = rng.random((layers, heads, P, P)) ** 4
    a /= a.sum(-1, keepdims=True)
    gt = rng.random((P, P)) < 0.1
    return a, gt


class _Attrs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.urls: list[str] = []
        self.ids: list[str] = []
        self.roots: list[dict] = []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self.urls += [v or "" for k, v in attrs.items() if k in ("src", "href", "xlink:href", "action")]
        if "id" in attrs:
            self.ids.append(attrs["id"])
        if W.EXPLORER_CLASS in (attrs.get("class") or "").split():
            self.roots.append(attrs)


def parse(html: str) -> _Attrs:
    p = _Attrs()
    p.feed(html)
    return p


def decode_png(b64: str) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(base64.b64decode(b64))))


def embedded_pngs(html: str) -> list[np.ndarray]:
    return [decode_png(b) for b in re.findall(r'href="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)]


def test_epipolar_explorer_is_self_contained_and_holds_its_inputs():
    im = images()
    F_est = RECTIFIED_F + 0.01
    e = X.epipolar_explorer(im[0], im[1], RECTIFIED_F, F_est, widget_id="epi")
    p = parse(e.html)
    assert all(u.startswith("data:image/png;base64,") for u in p.urls) and len(p.urls) == 2
    assert "http" not in e.html and "<link" not in e.html and "src=" not in e.html
    assert p.roots[0]["id"] == "epi" and p.roots[0]["data-explorer"] == "epipolar"
    assert p.roots[0]["data-state"] == "idle" and p.roots[0]["data-view1-size"] == "64,48"
    for suffix in ("-view1", "-view2", "-svg1", "-svg2", "-marker", "-line-gt", "-line-est", "-legend",
                   "-readout", "-data"):
        assert "epi" + suffix in p.ids
    assert len(set(p.ids)) == len(p.ids)
    pngs = embedded_pngs(e.html)
    np.testing.assert_array_equal(pngs[0], im[0])
    np.testing.assert_array_equal(pngs[1], im[1])
    d = e.data
    assert (d["W1"], d["H1"], d["W2"], d["H2"]) == (64, 48, 64, 48)
    np.testing.assert_allclose(np.reshape(d["F"]["gt"], (3, 3)), RECTIFIED_F / np.linalg.norm(RECTIFIED_F))
    np.testing.assert_allclose(np.reshape(d["F"]["est"], (3, 3)), F_est / np.linalg.norm(F_est))
    assert X.epipolar_explorer(im[0], im[1], RECTIFIED_F).data["F"]["est"] is None
    # the default id is stable (derived from the data), and the page is a whole document
    assert X.epipolar_explorer(im[0], im[1], RECTIFIED_F).widget_id == X.epipolar_explorer(im[0], im[1], RECTIFIED_F).widget_id
    assert e.page().startswith("<!DOCTYPE html>") and e._repr_html_() == e.html


def test_epipolar_explorer_downsampled_embedding_keeps_the_pixel_frame():
    im = images(100, 200)
    e = X.epipolar_explorer(im[0], im[1], RECTIFIED_F, embed_width=50, widget_id="small")
    assert [p.shape for p in embedded_pngs(e.html)] == [(25, 50, 3), (25, 50, 3)]
    assert 'viewBox="-0.5 -0.5 200 100"' in e.html and e.data["W1"] == 200
    assert e.nbytes < X.epipolar_explorer(im[0], im[1], RECTIFIED_F, widget_id="full").nbytes


def test_epipolar_explorer_refuses_bad_inputs():
    im = images()
    with pytest.raises(ValueError, match="3x3"):
        X.epipolar_explorer(im[0], im[1], np.eye(4))
    with pytest.raises(ValueError, match="image1"):
        X.epipolar_explorer(im[0, 0, 0], im[1], RECTIFIED_F)
    with pytest.raises(ValueError, match="widget_id"):
        X.epipolar_explorer(im[0], im[1], RECTIFIED_F, widget_id="a b:c")


def test_attention_explorer_data_decodes_back_within_the_quantisation():
    grid, ps = (4, 5), 6
    a, gt = attention_inputs(grid=grid)
    im = images(24, 30)
    scores = np.array([[0.1, np.nan, 0.3], [0.2, 0.9, 0.4]])
    e = X.attention_explorer(im[0], im[1], a, grid, ps, [3, 5], [0, 1, 2], gt, F=RECTIFIED_F, scores=scores,
                             widget_id="att")
    d = e.data
    L, H, P, _ = a.shape
    q = np.frombuffer(base64.b64decode(d["attention"]), np.uint8).reshape(L, H, P, P)
    row_max = np.frombuffer(base64.b64decode(d["row_max"]), "<f4").reshape(L, H, P)
    decoded = q / 255.0 * row_max[..., None]
    assert np.abs(decoded - a).max() <= a.max(-1, keepdims=True).max() / 510 + 1e-6
    np.testing.assert_array_equal(np.frombuffer(base64.b64decode(d["argmax"]), "<u2").reshape(L, H, P), a.argmax(-1))
    assert [sorted(t) for t in d["targets"]] == [np.flatnonzero(r).tolist() for r in gt]
    assert d["layers"] == [3, 5] and d["heads"] == [0, 1, 2] and d["grid"] == [4, 5] and d["patch_size"] == ps
    assert d["scores"][0][1] is None and d["scores"][1][1] == 0.9
    assert d["selected"] == [1, 1]  # the best-scoring head, NaN ignored
    p = parse(e.html)
    assert p.roots[0]["data-selected"] == "5,1" and p.roots[0]["data-state"] == "idle"
    assert all(u.startswith("data:image/png;base64,") for u in p.urls) and "http" not in e.html
    assert {f"att-cell-{l}-{h}" for l in (3, 5) for h in (0, 1, 2)} <= set(p.ids)
    for suffix in ("-svg1", "-svg2", "-source", "-overlay", "-targets", "-argmax", "-line", "-heatmap", "-readout"):
        assert "att" + suffix in p.ids
    np.testing.assert_array_equal(embedded_pngs(e.html)[1], im[1])


def test_attention_explorer_size_for_eight_layers_four_heads_144_patches():
    grid = (12, 12)
    rng = np.random.default_rng(0)
    a = rng.random((8, 4, 144, 144)).astype(np.float32)
    gt = np.eye(144, dtype=bool)
    im = images(96, 96)
    e = X.attention_explorer(im[0], im[1], a, grid, 8, range(8), range(4), gt, scores=rng.random((8, 4)))
    assert e.nbytes < 1_500_000
    with pytest.raises(ValueError, match="fewer layers or heads"):
        X.attention_explorer(im[0], im[1], a, grid, 8, range(8), range(4), gt, max_bytes=500_000)


def test_attention_explorer_refuses_mismatched_shapes():
    grid, ps = (4, 5), 6
    a, gt = attention_inputs(grid=grid)
    im = images(24, 30)
    args = dict(grid=grid, patch_size=ps, layers=[0, 1], heads=[0, 1, 2], gt_targets=gt)
    with pytest.raises(ValueError, match=r"grid\[0\] \* grid\[1\] = 20"):
        X.attention_explorer(im[0], im[1], a[:, :, :12], **args)
    with pytest.raises(ValueError, match=r"\(layers, heads, P1, P2\)"):
        X.attention_explorer(im[0], im[1], a[0], **args)
    with pytest.raises(ValueError, match="3 head labels"):
        X.attention_explorer(im[0], im[1], a[:, :2], **args)
    with pytest.raises(ValueError, match="gt_targets"):
        X.attention_explorer(im[0], im[1], a, **{**args, "gt_targets": gt[:5]})
    with pytest.raises(ValueError, match="scores"):
        X.attention_explorer(im[0], im[1], a, **args, scores=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="smaller than"):
        X.attention_explorer(im[0, :20], im[1], a, **args)
    with pytest.raises(ValueError, match="non-negative"):
        X.attention_explorer(im[0], im[1], a - 0.5, **args)
    with pytest.raises(ValueError, match="selected"):
        X.attention_explorer(im[0], im[1], a, **args, selected=(7, 0))


def test_text_repr_is_short():
    im = images()
    e = X.epipolar_explorer(im[0], im[1], RECTIFIED_F, widget_id="epi")
    assert repr(e).startswith("<epipolar explorer #epi") and len(repr(e)) < 80
