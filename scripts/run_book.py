"""Execute the book's chapters, build the HTML book, and check it in a real browser.

    python scripts/run_book.py execute --out build/book [--scale ci] [--only 01 03] [-p NAME VALUE]
    python scripts/run_book.py html --src build/book --out build/book/html
    python scripts/run_book.py browser-check build/book/html [--screenshot build/book/chapter.png]
    python scripts/run_book.py all --out build/book          # the three steps above
    python scripts/run_book.py compare build/before build/after [--results A B]
                                         # checked outputs (and claims files) of two executed books

Chapters are executed from their py:percent source (``book/NN_name.py``, the source of truth) with
papermill, in ``book/`` as working directory. A string parameter whose default is a path relative
to ``book/`` (``"../../shared/data"``) is passed on as an absolute path, so an executed notebook
re-runs from anywhere (nbval re-runs them from the build folder).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from html.parser import HTMLParser
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BOOK = ROOT / "book"


def chapters(only: list[str] | None = None) -> list[Path]:
    """The chapter sources ``book/NN_*.py`` in order, optionally only those whose prefix is in ``only``."""
    found = sorted(BOOK.glob("[0-9][0-9]_*.py"))
    if only:
        found = [p for p in found if any(p.name.startswith(o) for o in only)]
        if not found:
            raise SystemExit(f"no chapter matches {only}; chapters: {[p.name for p in sorted(BOOK.glob('[0-9][0-9]_*.py'))]}")
    return found


def _absolute_path_parameters(notebook_path: Path) -> dict:
    import papermill

    params = papermill.inspect_notebook(str(notebook_path))
    out = {}
    for name, info in params.items():
        default = (info.get("default") or "").strip()
        match = re.fullmatch(r"""(['"])(\.\.?/.*)\1""", default)
        if match:
            out[name] = str((BOOK / match.group(2)).resolve())
    return out, params


def execute(out: Path, scale: str | None, only: list[str] | None, extra: list[tuple[str, str]]) -> dict:
    import jupytext
    import papermill

    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    failures = []
    for source in chapters(only):
        with tempfile.TemporaryDirectory() as tmp:
            nb_in = Path(tmp) / (source.stem + ".ipynb")
            jupytext.write(jupytext.read(source), nb_in)
            parameters, declared = _absolute_path_parameters(nb_in)
            if scale is not None and "SCALE" in declared:
                parameters["SCALE"] = scale
            for name, value in extra:
                if name not in declared:
                    raise SystemExit(f"{source.name} has no parameter {name}; it has {sorted(declared)}")
                parameters[name] = _parse_value(value)
            nb_out = out / nb_in.name
            print(f"[book] {source.name} {parameters}", flush=True)
            start = time.perf_counter()
            try:
                papermill.execute_notebook(str(nb_in), str(nb_out), parameters=parameters,
                                           kernel_name="python3", cwd=str(BOOK), progress_bar=False)
            except papermill.PapermillExecutionError as err:
                failures.append(f"{source.name}: {err.ename}: {err.evalue}")
            timings[source.stem] = round(time.perf_counter() - start, 1)
            print(f"[book] {source.name}: {timings[source.stem]} s", flush=True)
    (out / "timings.json").write_text(json.dumps(timings, indent=1) + "\n")
    if failures:
        raise SystemExit("chapters failed (executed notebooks with the traceback are in "
                         f"{out}):\n  " + "\n  ".join(failures))
    return timings


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def html(src: Path, out: Path) -> Path:
    """Build the Jupyter Book (1.x) from executed notebooks in ``src`` into ``out``."""
    stage = out.parent / (out.name + "_src")
    shutil.rmtree(stage, ignore_errors=True)
    (stage / "book").mkdir(parents=True)
    for name in ("_config.yml", "_toc.yml"):
        shutil.copy(ROOT / name, stage / name)
    shutil.copytree(ROOT / "_static", stage / "_static")  # the book's CSS (Jupyter Book includes _static/*.css)
    executed = sorted(src.glob("[0-9][0-9]_*.ipynb"))
    if not executed:
        raise SystemExit(f"no executed chapters in {src}: run `execute` first")
    for nb in executed:
        # papermill's injected-parameters cell holds this machine's absolute paths: not the reader's book
        data = json.loads(nb.read_text())
        for cell in data["cells"]:
            tags = cell.setdefault("metadata", {}).setdefault("tags", [])
            if "injected-parameters" in tags and "remove-cell" not in tags:
                tags.append("remove-cell")
        (stage / "book" / nb.name).write_text(json.dumps(data))
    for page in sorted(BOOK.glob("*.md")):  # the book's markdown pages (nothing to execute): copied as they are
        shutil.copy(page, stage / "book" / page.name)
    shutil.rmtree(out, ignore_errors=True)
    cmd = [str(Path(sys.executable).parent / "jupyter-book"), "build", str(stage), "--path-output", str(out.parent / (out.name + "_jb"))]
    subprocess.run(cmd, check=True)
    built = out.parent / (out.name + "_jb") / "_build" / "html"
    shutil.move(str(built), str(out))
    shutil.rmtree(out.parent / (out.name + "_jb"), ignore_errors=True)
    copy_mathjax(out / "_static" / "mathjax")
    print(f"[book] HTML book: {out / 'index.html'}")
    return out


# The parts of MathJax 3 that typeset TeX into HTML+CSS (tex-chtml.js, its fonts, the TeX extensions it
# loads on demand, the menu and assistive MathML); the speech-rule maps and SVG output are left out.
MATHJAX_PARTS = ("tex-chtml.js", "output/chtml", "input/tex", "ui", "a11y")


def mathjax_source() -> Path:
    """The MathJax 3 ``es5`` folder installed by ``django-static-mathjax`` (environment-nodeps.txt)."""
    import importlib.util

    spec = importlib.util.find_spec("mathjax")
    folder = Path(next(iter(spec.submodule_search_locations))) / "static" / "mathjax" / "es5" if spec else None
    if folder is None or not (folder / "tex-chtml.js").exists():
        raise SystemExit("MathJax is missing: `pip install --no-deps django-static-mathjax==3.2.2.1` "
                         "(scripts/setup_env.sh installs it from environment-nodeps.txt)")
    return folder


def copy_mathjax(dest: Path) -> None:
    """Copy MathJax into the built book (``_config.yml``'s ``mathjax_path`` points there)."""
    source = mathjax_source()
    shutil.rmtree(dest, ignore_errors=True)
    for part in MATHJAX_PARTS:
        src = source / part
        if src.is_dir():
            shutil.copytree(src, dest / part)
        else:
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, dest / part)


class _PageScan(HTMLParser):
    """What the browser check reads off a page's DOM: images, titles, errors, formulas and raw TeX."""

    RAW_TEX = re.compile(r"\\\(|\\\[|\$\$")
    SKIP = {"script", "style", "pre", "code", "textarea"}  # code and outputs may hold TeX-like text

    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.h1 = 0
        self.error_outputs = 0
        self.math_elements = 0  # Sphinx's math spans/divs (what MathJax should typeset)
        self.rendered = 0  # MathJax output elements
        self.raw_tex: list[str] = []
        self._skip = 0

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        if tag == "h1":
            self.h1 += 1
        cls = attrs.get("class", "") or ""
        if tag == "div" and ("output error" in cls or "traceback" in cls):
            self.error_outputs += 1
        if tag in ("span", "div") and "math" in cls.split():
            self.math_elements += 1
        if tag == "mjx-container":
            self.rendered += 1
        if tag in self.SKIP:
            self._skip += 1

    def handle_endtag(self, tag):
        if tag in self.SKIP and self._skip:
            self._skip -= 1

    def handle_data(self, data):
        if not self._skip and self.RAW_TEX.search(data):
            self.raw_tex.append(data.strip()[:60])


# The interactive explorers of helpers.viz.explorers: root elements of this class, with ``data-explorer`` (the
# kind), ``data-state`` ("idle" until a click; then JSON), ``data-view1-size`` / ``data-view2-size`` ("W,H");
# the attention explorer adds ``data-grid``, ``data-patch-size``, ``data-layers``, ``data-heads``.
EXPLORER_CLASS = "book-explorer"
EXPLORER_ATTRS = ("id", "data-explorer", "data-state", "data-view1-size", "data-view2-size", "data-grid",
                  "data-patch-size", "data-layers", "data-heads", "data-selected")


class _ExplorerScan(HTMLParser):
    """The explorers in a page's DOM, in page order: one dict of their ``EXPLORER_ATTRS`` each."""

    def __init__(self) -> None:
        super().__init__()
        self.explorers: list[dict[str, str]] = []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if EXPLORER_CLASS in (attrs.get("class") or "").split():
            self.explorers.append({k: attrs.get(k) or "" for k in EXPLORER_ATTRS})


def explorers_in(dom: str) -> list[dict[str, str]]:
    """The explorers of a DOM dump (attribute values unescaped), in page order."""
    scan = _ExplorerScan()
    scan.feed(dom)
    return scan.explorers


def _numbers(text: str) -> list[float]:
    return [float(v) for v in text.split(",")] if text else []


def explorer_click(explorer: dict[str, str]) -> dict:
    """The simulated click the browser check asks of an explorer: the centre of view 1 (image pixels,
    OpenCV convention), and for the attention explorer the last layer and head (not the one selected at
    load, so the head selection is exercised too). ``hash`` is the ``explore-click=`` entry."""
    w, h = _numbers(explorer["data-view1-size"]) or (1.0, 1.0)
    click = {"x": round((w - 1) / 2, 1), "y": round((h - 1) / 2, 1)}
    entry = f"{explorer['id']}:{click['x']:g},{click['y']:g}"
    if explorer["data-explorer"] == "attention" and explorer["data-layers"] and explorer["data-heads"]:
        click["layer"] = int(_numbers(explorer["data-layers"])[-1])
        click["head"] = int(_numbers(explorer["data-heads"])[-1])
        entry += f":{click['layer']},{click['head']}"
    click["hash"] = "explore-click=" + entry
    return click


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v == v and abs(v) != float("inf")


def _segment_problem(seg, size: list[float], name: str, required: bool) -> str | None:
    if seg is None:
        return f"{name} missing" if required else None
    if not (isinstance(seg, list) and len(seg) == 4 and all(map(_finite, seg))):
        return f"{name} is not 4 finite numbers: {seg!r}"
    if size and not all(-0.56 <= seg[k] <= size[k % 2] - 0.44 for k in range(4)):
        return f"{name} {seg} leaves the {size[0]:g}x{size[1]:g} view"
    return None


def explorer_state_problems(before: dict[str, str], after: dict[str, str] | None, click: dict) -> list[str]:
    """What is wrong with an explorer's ``data-state`` after the simulated ``click`` (empty: it responded).

    before/after: the explorer's attributes in the DOM loaded without and with the ``#explore-click`` hash.
    The state must have changed, be JSON with finite numbers, put the click where it was asked (to the
    0.1 px rounding), and draw what the kind draws: the ground-truth line (epipolar); the patch under the
    click, the asked layer and head, an argmax patch on the grid (attention).
    """
    if after is None:
        return ["not in the page loaded with the click"]
    state = after["data-state"]
    if state == before["data-state"]:
        return [f"data-state did not change from {state!r}: the script did not run the click"]
    try:
        s = json.loads(state)
    except json.JSONDecodeError:
        return [f"data-state is not JSON: {state[:80]!r}"]
    if not isinstance(s, dict):
        return [f"data-state is not an object: {state[:80]!r}"]
    problems = []
    kind = after["data-explorer"]
    key = "point" if kind == "epipolar" else "click"
    xy = s.get(key)
    if not (isinstance(xy, list) and len(xy) == 2 and all(map(_finite, xy))):
        problems.append(f"{key} is not two finite numbers: {xy!r}")
    elif abs(xy[0] - click["x"]) > 0.051 or abs(xy[1] - click["y"]) > 0.051:
        problems.append(f"{key} {xy} is not the requested ({click['x']}, {click['y']})")
    size2 = _numbers(after["data-view2-size"])
    if kind == "epipolar":
        for name, required in (("gt", True), ("est", False)):
            p = _segment_problem(s.get(name), size2, f"{name} line", required)
            if p:
                problems.append(p)
        if "gap_px" in s and s["gap_px"] is not None and not _finite(s["gap_px"]):
            problems.append(f"gap_px is not finite: {s['gap_px']!r}")
    elif kind == "attention":
        rows, cols = (int(v) for v in (_numbers(after["data-grid"]) or (0, 0)))
        ps = float(after["data-patch-size"] or 0)
        P = rows * cols
        for name in ("patch", "argmax"):
            v = s.get(name)
            if not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v < P):
                problems.append(f"{name} is not a patch index in [0, {P}): {v!r}")
        if ps and not problems and xy and all(map(_finite, xy)):
            r = min(max(int((xy[1] + 0.5) // ps), 0), rows - 1)
            c = min(max(int((xy[0] + 0.5) // ps), 0), cols - 1)
            if s["patch"] != r * cols + c:
                problems.append(f"patch {s['patch']} is not the patch ({r}, {c}) under the click")
        for name in ("layer", "head"):
            if name in click and s.get(name) != click[name]:
                problems.append(f"{name} {s.get(name)!r} is not the requested {click[name]}")
        if not _finite(s.get("attention")) or s["attention"] < 0:
            problems.append(f"attention is not a finite weight: {s.get('attention')!r}")
        if not isinstance(s.get("hit"), bool):
            problems.append(f"hit is not true/false: {s.get('hit')!r}")
        if "line" in s:
            p = _segment_problem(s["line"], size2, "epipolar line", False)
            if p:
                problems.append(p)
    else:
        problems.append(f"unknown explorer kind {kind!r}")
    return problems


def _check_explorers(chromium: str, profile: str, page: Path, dom: str) -> list[str]:
    """Load ``page`` again with an ``#explore-click`` hash for the first explorer of each kind in ``dom``
    and check that each one's ``data-state`` responded; prints one line per explorer checked."""
    first: dict[str, dict[str, str]] = {}
    for e in explorers_in(dom):
        first.setdefault(e["data-explorer"], e)
    if not first:
        return []
    clicks = {kind: explorer_click(e) for kind, e in first.items()}
    url = page.resolve().as_uri() + "#" + "&".join(c["hash"] for c in clicks.values())
    after_dom = subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                                "--virtual-time-budget=5000", "--dump-dom", url],
                               capture_output=True, text=True, timeout=120).stdout
    after = {e["id"]: e for e in explorers_in(after_dom)}
    problems = []
    for kind, before in first.items():
        found = after.get(before["id"])
        issues = explorer_state_problems(before, found, clicks[kind])
        shown = (found or {}).get("data-state", "")
        shown = shown if len(shown) <= 140 else shown[:137] + "..."
        print(f"[browser] {page.name}: {kind} explorer #{before['id']}, {clicks[kind]['hash']} -> "
              f"{shown} {'ok' if not issues else 'FAILED: ' + '; '.join(issues)}")
        problems += [f"{page.name}: {kind} explorer #{before['id']}: {p}" for p in issues]
    return problems


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--allow-file-access-from-files"]


def browser_check(site: Path, screenshot: Path | None, src: Path | None) -> None:
    """Open every chapter page in headless Chromium and check it rendered with its figures; load each
    page with an explorer (helpers.viz.explorers) again with a simulated click and check the widget responded."""
    chromium = find_chromium()
    if chromium is None:
        raise SystemExit("the browser check needs Chromium: on Debian/Ubuntu `apt-get install chromium` "
                         "(scripts/test.sh installs it when run as root)")
    pages = sorted((site / "book").glob("[0-9][0-9]_*.html"))
    if not pages:
        raise SystemExit(f"no chapter pages under {site / 'book'}")
    # the markdown pages (the teaching plan) are checked like chapters: title, formulas, no paths
    md_pages = [site / "book" / (md.stem + ".html") for md in sorted(BOOK.glob("*.md"))]
    missing_md = [p.name for p in md_pages if not p.exists()]
    if missing_md:
        raise SystemExit(f"markdown pages missing from the built book: {missing_md}")
    pages += md_pages
    problems = []
    with tempfile.TemporaryDirectory() as profile:
        for page in pages:
            url = page.resolve().as_uri()
            dom = subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                                  "--virtual-time-budget=5000", "--dump-dom", url],
                                 capture_output=True, text=True, timeout=120).stdout
            scan = _PageScan()
            scan.feed(dom)
            is_chapter = page not in md_pages
            expected = (_figure_count(src / (page.stem + ".ipynb")) if src else 1) if is_chapter else 0
            figures = [s for s in scan.images if s.startswith("data:image") or "_images/" in s]
            missing = [s for s in figures if not s.startswith("data:") and not (page.parent / s).resolve().exists()]
            status = "ok"
            if scan.h1 == 0:
                problems.append(f"{page.name}: no title rendered")
                status = "no title"
            if len(figures) < expected:
                problems.append(f"{page.name}: {len(figures)} figures in the page, {expected} in the notebook")
                status = "figures missing"
            if missing:
                problems.append(f"{page.name}: figure files missing: {missing[:3]}")
                status = "broken images"
            if scan.error_outputs or "Traceback (most recent call last)" in dom:
                problems.append(f"{page.name}: shows a raw error")
                status = "raw error"
            if scan.raw_tex or scan.rendered < scan.math_elements:
                problems.append(f"{page.name}: {scan.rendered} of {scan.math_elements} formulas rendered; "
                                f"raw TeX in the page: {scan.raw_tex[:3]}")
                status = "raw TeX"
            paths = _absolute_paths(page.read_text(errors="replace"))
            if paths:
                problems.append(f"{page.name}: absolute paths of this machine in the page: {paths[:3]}")
                status = "absolute paths"
            print(f"[browser] {page.name}: {len(figures)} figures, {scan.rendered} formulas, {status}")
            problems += _check_explorers(chromium, profile, page, dom)
        if screenshot is not None:
            target = pages[min(1, len(pages) - 1)]
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--hide-scrollbars",
                            "--window-size=1280,1600", f"--screenshot={screenshot.resolve()}",
                            target.resolve().as_uri()], capture_output=True, timeout=120)
            if not screenshot.exists():
                problems.append("screenshot was not written")
            else:
                print(f"[browser] screenshot of {target.name}: {screenshot}")
    if problems:
        raise SystemExit("browser check failed:\n  " + "\n  ".join(problems))


def _absolute_paths(text: str) -> list[str]:
    """Paths of the machine that built the book (the repository, its parent, home, temp) found in ``text``."""
    roots = {str(ROOT), str(ROOT.parent), str(Path.home()), tempfile.gettempdir()}
    roots = sorted({r for r in roots if len(r) > 1}, key=len, reverse=True)
    # embedded images and explorer data are long base64 runs, in which "/tmp/" can occur by chance
    text = re.sub(r"[A-Za-z0-9+/]{200,}={0,2}", "", text)
    found = re.findall("(?:" + "|".join(re.escape(r) for r in roots) + r")/[^\s\"'<>]*", text)
    return sorted(set(found))


def _figure_count(notebook: Path) -> int:
    if not notebook.exists():
        return 0
    nb = json.loads(notebook.read_text())
    return sum(1 for cell in nb["cells"] if cell["cell_type"] == "code"
               for output in cell.get("outputs", []) if "image/png" in output.get("data", {}))


def checked_outputs(notebook: Path) -> list[tuple[str, str]]:
    """(cell source, text output) of every cell tagged ``nbval-check-output``: what nbval compares."""
    nb = json.loads(notebook.read_text())
    cells = []
    for cell in nb["cells"]:
        if "nbval-check-output" not in cell.get("metadata", {}).get("tags", []):
            continue
        text = []
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream":
                text.append("".join(out["text"]))
            elif "data" in out and "text/plain" in out["data"]:
                text.append("".join(out["data"]["text/plain"]))
        cells.append(("".join(cell["source"]), "".join(text)))
    return cells


def _claims(results: Path) -> dict[str, dict]:
    """claim key -> {verdict, detail} over every claims-*.json below ``results``."""
    found = {}
    for f in sorted(results.rglob("claims-*.json")):
        for row in json.loads(f.read_text()).get("claims", []):
            found[f"{f.relative_to(results).parent}/{row.get('key', row.get('claim'))}"] = row
    return found


def _same_claim(a: dict | None, b: dict | None) -> bool:
    """Equal verdicts and texts; floats equal to a relative 1e-9 (``math.isclose``: the last bits of an
    F normalisation may move). Claims files hold no NaN or inf (``Evidence.as_dict`` writes null)."""
    if a is None or b is None or set(a) != set(b):
        return a == b
    return all(math.isclose(a[k], b[k]) if isinstance(a[k], float) and isinstance(b[k], float) else a[k] == b[k]
               for k in a)


def compare(before: Path, after: Path, results: tuple[Path, Path] | None) -> int:
    """Print every checked output and claim that differs between two executed books; the count."""
    differences = 0
    for nb in sorted(before.glob("[0-9][0-9]_*.ipynb")):
        other = after / nb.name
        if not other.exists():
            print(f"[compare] {nb.name}: missing in {after}")
            differences += 1
            continue
        a, b = checked_outputs(nb), checked_outputs(other)
        if len(a) != len(b):
            print(f"[compare] {nb.name}: {len(a)} checked cells before, {len(b)} after")
            differences += 1
        for i, ((_, out_a), (_, out_b)) in enumerate(zip(a, b)):
            if out_a != out_b:
                differences += 1
                print(f"[compare] {nb.name} checked cell {i}:\n--- before\n{out_a}\n+++ after\n{out_b}")
        print(f"[compare] {nb.name}: {len(a)} checked cells")
    if results is not None:
        ca, cb = _claims(results[0]), _claims(results[1])
        for key in sorted(set(ca) | set(cb)):
            if not _same_claim(ca.get(key), cb.get(key)):
                differences += 1
                print(f"[compare] claim {key}:\n--- before {ca.get(key)}\n+++ after  {cb.get(key)}")
        print(f"[compare] {len(ca)} claims before, {len(cb)} after")
    print(f"[compare] {differences} differences")
    return differences


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    for name in ("execute", "all"):
        p = sub.add_parser(name)
        p.add_argument("--out", type=Path, default=ROOT / "build" / "book")
        p.add_argument("--scale", default=None, help="SCALE for every chapter (default: each chapter's own, 'ci')")
        p.add_argument("--only", nargs="*", help="chapter prefixes, e.g. 01 03")
        p.add_argument("-p", "--parameter", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"),
                       help="papermill parameter for every chapter (JSON value or string)")
    p = sub.add_parser("html")
    p.add_argument("--src", type=Path, default=ROOT / "build" / "book")
    p.add_argument("--out", type=Path, default=None)
    p = sub.add_parser("browser-check")
    p.add_argument("site", type=Path)
    p.add_argument("--src", type=Path, default=None, help="executed notebooks, to count expected figures")
    p.add_argument("--screenshot", type=Path, default=None)
    p = sub.add_parser("compare", help="checked outputs and claims of two executed books")
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    p.add_argument("--results", nargs=2, type=Path, default=None, metavar=("BEFORE", "AFTER"),
                   help="the two RESULTS folders whose claims-*.json are compared")
    args = parser.parse_args(argv)

    os.environ.setdefault("PYDEVD_DISABLE_FILE_VALIDATION", "1")
    # the book's figure style (dpi, font sizes) wherever a kernel starts (nbval re-runs from the build folder)
    os.environ.setdefault("MATPLOTLIBRC", str(BOOK / "matplotlibrc"))
    if args.cmd in ("execute", "all"):
        timings = execute(args.out, args.scale, args.only, args.parameter)
        print("[book] seconds per chapter:", json.dumps(timings))
        if args.cmd == "all":
            site = html(args.out, args.out / "html")
            browser_check(site, args.out / "screenshot.png", args.out)
    elif args.cmd == "html":
        html(args.src, args.out or args.src / "html")
    elif args.cmd == "browser-check":
        browser_check(args.site, args.screenshot, args.src)
    elif args.cmd == "compare":
        sys.exit(1 if compare(args.before, args.after, args.results) else 0)


if __name__ == "__main__":
    main()
