"""The interactive HTML replay, opened in a real browser (Debian's headless Chromium).

``make venv`` installs the ``chromium`` package when it is missing; these browser tests are
skipped only where no Chromium could be installed.
"""

import json
import re
import shutil
import subprocess

import numpy as np
import pytest
from perimeter_defense import PerimeterDefenseEnv, RuleBasedPolicy
from perimeter_defense.replay_html import build_figure, record_episode, write_html

CHROMIUM = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(b)), None)
needs_browser = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium on this machine and it could not be installed (make venv runs "
           "`apt-get install chromium` when it can)")
# offline: every request outside the machine goes to a closed port
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--proxy-server=http://127.0.0.1:9", "--proxy-bypass-list=<-loopback>",
         "--no-first-run", "--disable-extensions", "--enable-logging=stderr", "--v=0",
         "--virtual-time-budget=8000"]

PROBE = """<script>
window.__errors = [];
window.addEventListener('error', e => window.__errors.push('error: ' + e.message));
window.addEventListener('unhandledrejection', e => window.__errors.push('rejection: ' + e.reason));
const __ce = console.error;
console.error = function(...a) { window.__errors.push('console.error: ' + a.join(' '));
                                 __ce.apply(console, a); };
window.addEventListener('load', () => setTimeout(() => {
  const gd = document.querySelector('.js-plotly-plot');
  const r = {errors: window.__errors, plots: document.querySelectorAll('.js-plotly-plot').length,
             canvases: document.querySelectorAll('canvas').length,
             traces: gd && gd.data ? gd.data.length : 0,
             frames: gd && gd._transitionData ? gd._transitionData._frames.length : 0,
             sliders: document.querySelectorAll('.slider-container').length,
             buttons: document.querySelectorAll('.updatemenu-button').length,
             legend: document.querySelectorAll('.legend .traces').length,
             fetched: performance.getEntriesByType('resource').map(e => e.name)};
  const p = document.createElement('pre'); p.id = '__probe'; p.textContent = JSON.stringify(r);
  document.body.appendChild(p);
}, 1500));
</script>"""


@pytest.fixture(scope="module")
def episode():
    env = PerimeterDefenseEnv(5, seed=0)
    return record_episode(env, RuleBasedPolicy(env))


@pytest.fixture(scope="module")
def page(episode, tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "replay.html"
    write_html(episode, str(path), "rule-based 5v5")
    return path


def test_episode_record_has_the_outcomes(episode):
    n_events = {k: sum(e["kind"] == k for e in episode["events"]) for k in ("capture", "breach")}
    # every attacker ends either intercepted or through the perimeter, once
    assert n_events["capture"] + n_events["breach"] == 5
    assert n_events["capture"] / 5 == pytest.approx(episode["success_rate"])
    assert n_events["breach"] == episode["breaches"]
    R = episode["radius"]
    for e in episode["events"]:
        if e["kind"] == "breach":
            assert np.linalg.norm(e["where"]) < R + 0.02 + 1e-5
        else:
            d = episode["defenders"][e["step"], e["defender"]]
            assert np.linalg.norm(d - np.array(e["where"])) < 0.1
    assert episode["breach_points"].shape == (5, 3)
    assert np.allclose(np.linalg.norm(episode["breach_points"], axis=-1), R, atol=1e-4)


def test_figure_has_the_parts(episode):
    fig = build_figure(episode)
    names = {t.name for t in fig.data}
    for want in ("perimeter (hemisphere)", "ground", "attackers", "breach point B*",
                 "capture (where, when)", "breach (where, when)"):
        assert want in names, want
    assert any(n.startswith("defenders: ") for n in names)
    hemisphere = next(t for t in fig.data if t.name == "perimeter (hemisphere)")
    assert 0 < hemisphere.opacity < 1
    scene = fig.layout.scene
    ranges = [scene.xaxis.range, scene.yaxis.range, scene.zaxis.range]
    lengths = [r[1] - r[0] for r in ranges]
    ratio = [scene.aspectratio.x, scene.aspectratio.y, scene.aspectratio.z]
    # equal axes: the drawn length per unit is the same on x, y, z
    per_unit = [a / b for a, b in zip(ratio, lengths)]
    assert np.allclose(per_unit, per_unit[0])
    assert len(fig.frames) == len(fig.layout.sliders[0].steps) > 10
    labels = [b.label for b in fig.layout.updatemenus[0].buttons]
    assert labels == ["play", "pause"]


def test_file_is_self_contained_and_small(page):
    html = page.read_text()
    assert page.stat().st_size < 5_000_000  # a 5v5 episode, plotly.js inlined
    assert not re.search(r"<script[^>]*\ssrc=", html)  # the library is inline ...
    assert not re.search(r"<link[^>]*\shref=", html)  # ... and nothing else is linked
    assert "Plotly.newPlot" in html


def _run(args, timeout=120):
    return subprocess.run([CHROMIUM, *FLAGS, *args], capture_output=True, text=True, check=False,
                          timeout=timeout)


@needs_browser
def test_opens_in_chromium_without_errors(page, tmp_path):
    probed = tmp_path / "probed.html"
    probed.write_text(page.read_text().replace("<head>", "<head>" + PROBE, 1))
    res = _run(["--dump-dom", probed.as_uri()])
    m = re.search(r'<pre id="__probe">(.*?)</pre>', res.stdout, re.DOTALL)
    assert m, f"the page never finished loading: {res.stderr[-2000:]}"
    report = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert report["errors"] == []
    assert report["plots"] == 1 and report["canvases"] >= 1  # the WebGL scene was drawn
    assert report["frames"] > 10 and report["sliders"] == 1 and report["buttons"] == 2
    assert report["legend"] >= 8
    assert "Uncaught" not in res.stderr
    # nothing was fetched from outside the file (and with the dead proxy nothing could be)
    assert [u for u in report["fetched"] if not u.startswith(("file:", "data:", "blob:"))] == []


@needs_browser
def test_screenshot_is_not_blank(page, tmp_path):
    import matplotlib.image as mpimg

    shot = tmp_path / "shot.png"
    res = _run([f"--screenshot={shot}", "--window-size=1200,900", page.as_uri()])
    assert shot.exists(), res.stderr[-2000:]
    img = mpimg.imread(str(shot))[..., :3]
    assert img.shape[:2] == (900, 1200)
    plot = img[200:700, 250:950]  # the 3D scene, away from the legend and the slider
    colours = np.unique((plot * 255).round().astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 200, len(colours)
    assert (plot.std(axis=(0, 1)) > 0.05).any()
