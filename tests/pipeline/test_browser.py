"""The report page in a real browser (Debian's headless Chromium; nothing is downloaded): every
image loads, the viewer changes the image on a click, no console errors; a screenshot is saved.
Skipped when no Chromium is installed, unless TSMH_REQUIRE_BROWSER=1 (set by .ci/run)."""
import json
import os
import re
import shutil
import subprocess

import pytest

from harness.pipeline import report
from harness.scene import spec
from tests.conftest import tiny_sphere


def _chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if exe:
        return exe
    if os.environ.get("TSMH_REQUIRE_BROWSER") == "1":
        pytest.fail("TSMH_REQUIRE_BROWSER=1 but no chromium on PATH (`make test` installs Debian's chromium)")
    pytest.skip("no chromium on PATH: the browser test needs Debian's chromium package (`make test` installs it)")


def _run(exe, *args, timeout=120):
    return subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                           "--virtual-time-budget=8000", *args], capture_output=True, text=True, timeout=timeout)


def _tiny_report(tmp_path, monkeypatch=None):
    (tmp_path / "tiny.toml").write_text(spec.dump(tiny_sphere("Skin1", 16)))
    suite = tmp_path / "suite.toml"
    suite.write_text('scenes = ["tiny.toml"]\nvariants = ["paper", "tsm_256"]\nreference_spp = 32\ndipole_samples = 500\n'
                     '[[renderers]]\nname = "ssss"\n'
                     'command = "{python} -m harness.methods.examples.ssss_blur {scene_json} {out_exr} {out_json}"\n')
    return report.run(str(suite), tmp_path / "rep", report.Gating(tmp_path / "h.sqlite"), progress=False, log=lambda *a: None)


@pytest.mark.gl
def test_report_page_in_headless_chromium(tmp_path):
    exe = _chromium()
    r = _tiny_report(tmp_path)
    page = r["out_dir"] / "index.html"
    dom = _run(exe, "--dump-dom", f"file://{page}#selftest")
    m = re.search(r'<pre id="tsmh-selftest">([^<]*)</pre>', dom.stdout)
    assert m, f"the page's self-test did not run: {dom.stderr[-2000:]}"
    res = json.loads(m.group(1).replace("&quot;", '"'))
    assert res["viewers"] == 1 and res["changed_on_click"] == 1, res
    assert res["images"] >= 4 and res["broken_images"] == [], res
    assert res["errors"] == [], res
    shot = tmp_path / "report.png"
    _run(exe, "--window-size=1200,2000", f"--screenshot={shot}", f"file://{page}")
    assert shot.stat().st_size > 10_000
    print(f"screenshot: {shot}")
    # the page links every EXR of the run and report.json
    html = page.read_text()
    exrs = sorted(p.relative_to(r["out_dir"]).as_posix() for p in (r["out_dir"] / "images").glob("*.exr"))
    assert exrs and all(f'href="{e}"' in html for e in exrs), [e for e in exrs if f'href="{e}"' not in html]
    assert 'href="report.json"' in html


@pytest.mark.gl
def test_a_missing_artefact_is_a_labelled_placeholder_and_a_report_error(tmp_path, monkeypatch):
    from harness.present import plots

    monkeypatch.setattr(plots, "pareto_png", lambda path, *a, **k: path)   # "written", but not there
    r = _tiny_report(tmp_path)
    errs = r["report"]["report_errors"]
    assert errs and all("pareto.png" in e for e in errs)
    html = (r["out_dir"] / "index.html").read_text()
    assert 'class="missing">missing: images/tiny-Skin1.pareto.png' in html
    assert "report error(s)" in html


@pytest.mark.gl
def test_compare_page_in_headless_chromium(tmp_path):
    """`tsmh compare --out DIR` writes DIR/index.html: the report's sections (viewer, strips,
    best table) for an ad-hoc compare, which the browser opens without errors."""
    from click.testing import CliRunner

    from harness.cli import main

    exe = _chromium()
    (tmp_path / "tiny.toml").write_text(spec.dump(tiny_sphere("Skin1", 64)))   # large enough to scroll when zoomed
    out = tmp_path / "cmp"
    r = CliRunner().invoke(main, ["compare", str(tmp_path / "tiny.toml"), "--variants", "paper,tsm_256",
                                  "--reference", "dipole", "--out", str(out)])
    assert r.exit_code == 0, r.output
    page = out / "index.html"
    assert page.exists() and f"page: {page}" in r.output
    dom = _run(exe, "--dump-dom", f"file://{page}#selftest")
    m = re.search(r'<pre id="tsmh-selftest">([^<]*)</pre>', dom.stdout)
    assert m, f"the page's self-test did not run: {dom.stderr[-2000:]}"
    res = json.loads(m.group(1).replace("&quot;", '"'))
    assert res["viewers"] == 1 and res["changed_on_click"] == 1 and res["broken_images"] == [] and res["errors"] == [], res
    # the viewer: the read-out follows key switches, zoom keeps the point under the pointer, and
    # FLIP maps are dimmed where the metrics do not count (the silhouette band)
    assert res.get("readout_follows_keys") == 1 and res.get("zoom_keeps_point") == 1 and res.get("masked_pixels", 0) > 0, res
    html = page.read_text()
    assert "Best method per scene and material" in html and 'href="records.json"' in html
    assert json.loads((out / "records.json").read_text())["records"]


_BOUNDS_JS = """
var out = {charts: 0, checked: 0, clipped: []};
document.querySelectorAll("div.chart").forEach(function (div) {
  var svg = div.querySelector("svg"); if (!svg) return;
  out.charts++;
  var r = svg.getBoundingClientRect();
  svg.querySelectorAll("g[id^='text_'], g[id^='legend_']").forEach(function (g) {
    var b = g.getBoundingClientRect();
    if (!(b.width > 0 && b.height > 0)) return;
    out.checked++;
    if (b.left < r.left - 1 || b.right > r.right + 1 || b.top < r.top - 1 || b.bottom > r.bottom + 1)
      out.clipped.push(div.dataset.file + " " + g.id);
  });
});
var pre = document.createElement("pre"); pre.id = "bounds"; pre.textContent = JSON.stringify(out);
document.body.appendChild(pre);
"""


def _chart_bounds(exe, folder, tmp_path) -> dict:
    """Every chart's SVG inline in one page: the bounds of each title, label and legend
    (matplotlib's text_N and legend_N groups) against its figure's, in the browser."""
    svgs = sorted(folder.rglob("*.svg"))
    body = "".join(f'<div class="chart" data-file="{p.name}">{p.read_text().split("?>", 1)[-1]}</div>' for p in svgs)
    page = tmp_path / "bounds.html"
    page.write_text(f"<!doctype html><html><body>{body}<script>{_BOUNDS_JS}</script></body></html>")
    dom = _run(exe, "--window-size=1400,1000", "--dump-dom", f"file://{page}").stdout
    m = re.search(r'<pre id="bounds">([^<]*)</pre>', dom)
    assert m, "the bounds script did not run"
    return {**json.loads(m.group(1).replace("&quot;", '"')), "files": [p.name for p in svgs]}


@pytest.mark.gl
def test_case_sections_are_collapsed_and_a_link_opens_its_case(tmp_path):
    """With several cases the page stays short: every case's section is closed (each summary
    names its methods and FLIP range), the page as first shown is under 1,600 px tall at 1400 px
    wide, the summary's at-a-glance table is there, a link to a case opens it, and no chart's title,
    label or legend falls outside its figure."""
    from click.testing import CliRunner

    from harness.cli import main

    exe = _chromium()
    (tmp_path / "tiny.toml").write_text(spec.dump(tiny_sphere("Skin1", 16)))
    out = tmp_path / "cmp"
    r = CliRunner().invoke(main, ["compare", str(tmp_path / "tiny.toml"), "--variants", "paper", "--materials",
                                  "Skin1,Marble,Ketchup", "--reference", "dipole", "--out", str(out)])
    assert r.exit_code == 0, r.output
    page = out / "index.html"
    dom = _run(exe, "--dump-dom", f"file://{page}").stdout
    tags = re.findall(r'<details class="case" id="([^"]+)"( open="")?>', dom)
    assert [t[0] for t in tags] == ["sec-tiny-Skin1", "sec-tiny-Marble", "sec-tiny-Ketchup"], tags
    assert [bool(t[1]) for t in tags] == [False, False, False], tags
    assert "1 method(s), FLIP" in dom
    dom = _run(exe, "--dump-dom", f"file://{page}#sec-tiny-Ketchup").stdout
    assert re.search(r'<details class="case" id="sec-tiny-Ketchup" open="">', dom), "the link did not open its case"
    dom = _run(exe, "--window-size=1400,1000", "--dump-dom", f"file://{page}#selftest").stdout
    res = json.loads(re.search(r'<pre id="tsmh-selftest">([^<]*)</pre>', dom).group(1).replace("&quot;", '"'))
    assert res["errors"] == [] and res["broken_images"] == [], res
    assert 0 < res["collapsed_height_px"] < 1600, res
    assert "At a glance" in dom
    bounds = _chart_bounds(exe, out, tmp_path)
    assert bounds["charts"] >= 4 and bounds["checked"] >= 20, bounds
    assert bounds["clipped"] == [], bounds
