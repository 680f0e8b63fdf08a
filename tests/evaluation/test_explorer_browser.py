"""The mode explorer in a real browser: move a slider, read the readout (headless Chromium).

Neither ``websocket-client`` nor ``websockets`` is installed, so the DevTools
protocol is not used: the page is opened with ``?explorer-set=I:S`` in its
address, which makes the explorer's own script set slider ``I`` to ``S``,
dispatch the slider's ``input`` event as a user's drag does, and write the
readout into the explorer's ``data-readout`` attribute; ``--dump-dom`` returns
the page after its scripts ran.
"""

import html
import re
import shutil
import subprocess

import numpy as np
import pytest

from igl_tubecorr.evaluation.explorer import explorer_html
from igl_tubecorr.mesh._testing import tube
from igl_tubecorr.model import ShapeModel

CHROMIUM = next((shutil.which(c) for c in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(c)), None)

pytestmark = pytest.mark.skipif(CHROMIUM is None,
                                reason="needs headless chromium (apt-get install chromium)")


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """A page holding the explorer of a 6-shape model (radius and length vary)."""
    rng = np.random.default_rng(0)
    V0, F = tube(24, 10, radius=1.0)
    X = np.stack([V0 * np.array([r, r, L]) for r, L in
                  zip(1 + 0.1 * rng.standard_normal(6), 1 + 0.1 * rng.standard_normal(6),
                      strict=True)])
    m = ShapeModel().fit(X)
    Z = m.scores_ / np.sqrt(np.maximum(m.eigenvalues_, 1e-300))
    path = tmp_path_factory.mktemp("explorer") / "page.html"
    path.write_text("<!DOCTYPE html><html><body>"
                    + explorer_html(m.mean_, m.modes_, m.eigenvalues_, F, scores=Z, units="mm")
                    + "</body></html>")
    return path, Z


def _open(path, query, tmp_path):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
           "--disable-background-networking", "--no-first-run",
           f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom",
           f"file://{path}?{query}"]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    root = re.search(r'<div id="explorer"[^>]*>', dom)
    assert root is not None, dom[-2000:]
    attrs = dict(re.findall(r'([\w-]+)="([^"]*)"', root.group(0)))
    return {k: html.unescape(v) for k, v in attrs.items()}, dom


def _sd(x):
    return f"{'+' if x >= 0 else chr(0x2212)}{abs(x):.2f} sd"


def test_slider_moves_the_shape_and_the_readout(page, tmp_path):
    path, Z = page
    hi = float(Z[:, 0].max())
    want = round(0.5 * min(hi, 2.0), 2)
    attrs, dom = _open(path, f"explorer-set=0:{want}", tmp_path)
    assert attrs["data-slider"] == f"{want:g}"
    assert attrs["data-readout"].startswith(f"mode 1: {_sd(want)}")
    # the label beside the slider says the same, and the surface was drawn
    assert re.search(rf'class="v0">{re.escape(_sd(want))}<', dom)
    assert "drawn " in dom


def test_slider_stops_at_the_training_range(page, tmp_path):
    path, Z = page
    lo, hi = max(-2.0, float(Z[:, 0].min())), min(2.0, float(Z[:, 0].max()))
    attrs, _ = _open(path, "explorer-set=0:9", tmp_path)
    shown = float(attrs["data-slider"])
    assert hi - 0.01 <= shown <= hi  # the highest training score, not +9 sd
    assert attrs["data-readout"].startswith(f"mode 1: {_sd(shown)}")
    attrs, _ = _open(path, "explorer-set=0:-9", tmp_path)
    assert lo <= float(attrs["data-slider"]) <= lo + 0.01
