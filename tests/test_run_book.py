"""The HTML book's checks (scripts/run_book.py) catch what they are meant to: raw TeX, machine paths,
missing MathJax. The browser itself runs in scripts/test.sh; these test the page scan it feeds."""

from __future__ import annotations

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
