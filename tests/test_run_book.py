"""The HTML book's checks (scripts/run_book.py) catch what they are meant to: raw TeX, machine paths,
missing MathJax. The browser itself runs in scripts/test.sh; these test the page scan it feeds."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import run_book  # noqa: E402


def scan(dom: str) -> run_book._PageScan:
    s = run_book._PageScan()
    s.feed(dom)
    return s


def test_rendered_formula_passes_and_raw_tex_is_caught():
    ok = scan('<p>Let <span class="math notranslate nohighlight"><mjx-container jax="CHTML">'
              '<mjx-math>x</mjx-math></mjx-container></span> be.</p>')
    assert ok.math_elements == 1 and ok.rendered == 1 and not ok.raw_tex
    raw = scan(r'<p>Let <span class="math notranslate nohighlight">\(\mathbf x_2^\top F x_1 = 0\)</span></p>'
               r'<div class="math notranslate nohighlight">\[E = [t]_\times R\]</div><p>$$a$$</p>')
    assert raw.math_elements == 2 and raw.rendered == 0 and len(raw.raw_tex) == 3


def test_tex_like_text_in_code_and_scripts_is_not_raw_tex():
    s = scan(r'<pre>print("\(x\)")</pre><code>$$</code><script>var a = "\\[";</script>'
             r'<style>p::before{content:"\("}</style>')
    assert not s.raw_tex


def test_machine_paths_are_found():
    page = f'<pre>loaded {ROOT}/helpers/weights/organism_final.safetensors; ok</pre><p>helpers/weights</p>'
    assert run_book._absolute_paths(page) == [f"{ROOT}/helpers/weights/organism_final.safetensors;"]
    assert run_book._absolute_paths("<p>checkpoints/vggt/model.pt</p>") == []


def test_mathjax_ships_with_the_environment(tmp_path):
    run_book.copy_mathjax(tmp_path / "mathjax")
    assert (tmp_path / "mathjax" / "tex-chtml.js").stat().st_size > 500_000
    assert any((tmp_path / "mathjax" / "output" / "chtml" / "fonts" / "woff-v2").glob("MathJax_Main-Regular.woff"))
    assert (tmp_path / "mathjax" / "input" / "tex" / "extensions" / "boldsymbol.js").exists()


def _explorer_dom(epi_state: str, att_state: str) -> str:
    """A DOM dump as Chromium writes it: the state's JSON is attribute-escaped."""
    import html

    return (f'<div id="epi" class="book-explorer epipolar-explorer" data-explorer="epipolar" '
            f'data-state="{html.escape(epi_state)}" data-view1-size="741,500" data-view2-size="741,500"><svg></svg></div>'
            f'<p>text</p><div id="att" class="book-explorer attention-explorer" data-explorer="attention" '
            f'data-state="{html.escape(att_state)}" data-view1-size="96,96" data-view2-size="96,96" data-grid="12,12" '
            f'data-patch-size="8" data-layers="0,1,2" data-heads="0,1,2,3" data-selected="2,0"></div>')


EPI_OK = '{"point":[370,249.5],"gt":[-0.5,249.5,740.5,249.5],"est":[-0.5,250.1,740.5,248.9],"gap_px":0.1}'
ATT_OK = ('{"click":[47.5,47.5],"layer":2,"head":3,"patch":78,"row":6,"col":6,"argmax":79,"argmax_rc":[6,7],'
          '"attention":0.41,"hit":true,"targets":2,"line":[-0.5,47.2,95.5,48.0]}')


def test_explorer_states_are_parsed_from_the_dom():
    found = run_book.explorers_in(_explorer_dom(EPI_OK, ATT_OK))
    assert [e["id"] for e in found] == ["epi", "att"]
    assert [e["data-explorer"] for e in found] == ["epipolar", "attention"]
    assert json.loads(found[0]["data-state"])["gt"] == [-0.5, 249.5, 740.5, 249.5]
    assert json.loads(found[1]["data-state"])["patch"] == 78
    clicks = [run_book.explorer_click(e) for e in found]
    assert clicks[0] == {"x": 370.0, "y": 249.5, "hash": "explore-click=epi:370,249.5"}
    assert clicks[1]["hash"] == "explore-click=att:47.5,47.5:2,3"


def test_explorer_state_check_passes_a_response_and_catches_failures():
    idle = {e["id"]: e for e in run_book.explorers_in(_explorer_dom("idle", "idle"))}
    after = {e["id"]: e for e in run_book.explorers_in(_explorer_dom(EPI_OK, ATT_OK))}
    clicks = {k: run_book.explorer_click(e) for k, e in idle.items()}

    def problems(kind, state):
        dom = _explorer_dom(state, ATT_OK) if kind == "epi" else _explorer_dom(EPI_OK, state)
        got = {e["id"]: e for e in run_book.explorers_in(dom)}
        return run_book.explorer_state_problems(idle[kind], got[kind], clicks[kind])

    assert run_book.explorer_state_problems(idle["epi"], after["epi"], clicks["epi"]) == []
    assert run_book.explorer_state_problems(idle["att"], after["att"], clicks["att"]) == []
    assert "did not change" in problems("epi", "idle")[0]
    assert "not JSON" in problems("epi", "{point: 1}")[0]
    assert run_book.explorer_state_problems(idle["epi"], None, clicks["epi"]) == ["not in the page loaded with the click"]
    assert any("gt line" in p for p in problems("epi", EPI_OK.replace("-0.5,249.5,740.5,249.5", "null,249.5,740.5,249.5")))
    assert any("gt line missing" in p for p in problems("epi", '{"point":[370,249.5],"gt":null}'))
    assert any("leaves" in p for p in problems("epi", EPI_OK.replace("740.5,249.5]", "900,249.5]")))
    assert any("requested" in p for p in problems("epi", EPI_OK.replace("[370,", "[10,")))
    assert any("under the click" in p for p in problems("att", ATT_OK.replace('"patch":78', '"patch":77')))
    assert any("head 0 is not the requested 3" in p for p in problems("att", ATT_OK.replace('"head":3', '"head":0')))
    assert any("argmax" in p for p in problems("att", ATT_OK.replace('"argmax":79', '"argmax":144')))
    assert any("attention" in p for p in problems("att", ATT_OK.replace('"attention":0.41', '"attention":null')))


def test_base64_data_is_not_taken_for_a_machine_path():
    import tempfile

    tmp = tempfile.gettempdir()
    blob = "QUJD" * 100 + tmp + "/" + "QUJD" * 100
    assert run_book._absolute_paths(f'<img src="data:image/png;base64,{blob}">') == []
    assert run_book._absolute_paths(f"<p>{blob} and {tmp}/x.png</p>") == [f"{tmp}/x.png"]
