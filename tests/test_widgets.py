"""helpers.viz.widgets: the line clipping every explorer draws with, and the script's core (under node,
when installed) agreeing with the Python reference."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from helpers.viz import widgets as W


def test_clip_line_reference():
    # the row y = 10 of a 64 x 48 image; a vertical line; a diagonal through a corner; a miss; the epipole
    assert W.clip_line([0, 1, -10], 64, 48) == (-0.5, 10.0, 63.5, 10.0)
    assert W.clip_line([1, 0, -3], 64, 48) == (3.0, -0.5, 3.0, 47.5)
    assert W.clip_line([1, -1, 0], 64, 48) == pytest.approx((-0.5, -0.5, 47.5, 47.5))
    assert W.clip_line([0, 1, 100], 64, 48) is None
    assert W.clip_line([0, 0, 1], 64, 48) is None


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed: the script's core is not run")
def test_script_core_agrees_with_python_under_node():
    rng = np.random.default_rng(0)
    lines = rng.standard_normal((200, 3)) * [1, 1, 40]
    lines[:5, 0] = 0  # rows
    lines[5:10, 1] = 0  # columns
    cases = {"lines": lines.tolist(), "W": 64, "H": 48}
    program = W.CORE_JS + """
const C = JSON.parse(require("fs").readFileSync(0, "utf8"));
console.log(JSON.stringify({
  clip: C.lines.map((l) => BX.clipLine(l, C.W, C.H)),
  hash: [BX.parseHash("#a=1&explore-click=w1:12.5,7&explore-click=w2:1,2:4,0", "w1"),
         BX.parseHash("#explore-click=w2:1,2:4,0", "w2"), BX.parseHash("#explore-click=w2:x,2", "w2")],
  patch: [BX.patchAt(-0.5, -0.5, 8, 12, 12), BX.patchAt(7.49, 7.5, 8, 12, 12), BX.patchAt(200, 3, 8, 12, 12)],
}));
"""
    out = subprocess.run(["node", "-e", program], input=json.dumps(cases), capture_output=True, text=True,
                         timeout=30, check=True)
    got = json.loads(out.stdout)
    for l, seg in zip(lines, got["clip"]):
        ref = W.clip_line(l, 64, 48)
        assert (seg is None) == (ref is None), (l, seg, ref)
        if ref is not None:
            np.testing.assert_allclose(seg, ref, atol=1e-9)
    assert sum(s is not None for s in got["clip"]) > 50
    assert got["hash"] == [[{"x": 12.5, "y": 7, "extra": None}], [{"x": 1, "y": 2, "extra": [4, 0]}], []]
    assert got["patch"] == [[0, 0], [1, 0], [0, 11]]
