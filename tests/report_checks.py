"""Checks of the reports as a reader sees them: the HTML in a real headless browser (every image loads, no console
error, nothing wider than its box at 1280 px) and the PDF pages (every word on its page, no two words on top of each
other, no ink touching a page edge: nothing clipped). They need ``chromium`` and ``poppler-utils``; .ci/run installs
them where they are missing."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
POPPLER = shutil.which("pdftotext") and shutil.which("pdftoppm")

#: Run in the page after it loaded: the images, the errors, what overflows, written into the DOM for --dump-dom.
_PROBE = """
<script>
window.__errors = [];
window.addEventListener('error', e => window.__errors.push(String(e.message || e.target && e.target.src || e)), true);
const _ce = console.error; console.error = (...a) => { window.__errors.push(a.join(' ')); _ce(...a); };
window.addEventListener('load', () => {
  const imgs = [...document.images];
  const width = document.documentElement.clientWidth;
  const over = [];
  for (const el of document.body.querySelectorAll('*')) {
    const r = el.getBoundingClientRect();
    if (r.width === 0 && r.height === 0) continue;
    if (r.right > width + 1) over.push(el.tagName + ' right ' + Math.round(r.right) + ' > ' + width);
    const cs = getComputedStyle(el);
    if (cs.overflowX !== 'visible' && el.scrollWidth > el.clientWidth + 1)
      over.push(el.tagName + ' scroll ' + el.scrollWidth + ' > ' + el.clientWidth);
  }
  const out = {images: imgs.length, loaded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
               errors: window.__errors, overflow: over.slice(0, 20), width: width};
  const pre = document.createElement('pre'); pre.id = '__check'; pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>
"""


def browser_check(html: Path, width: int = 1280) -> dict:
    """The report in headless Chromium at ``width`` px: ``{images, loaded, errors, overflow, width}``."""
    text = Path(html).read_text(encoding="utf-8")
    probe = text.replace("<head>", "<head>" + _PROBE, 1)
    with tempfile.TemporaryDirectory() as d:
        page = Path(d) / "page.html"
        page.write_text(probe, encoding="utf-8")
        r = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", f"--window-size={width},1000",
                            "--virtual-time-budget=10000", "--dump-dom", page.as_uri()],
                           capture_output=True, text=True, timeout=180)
    m = re.search(r'<pre id="__check">(.*?)</pre>', r.stdout, re.S)
    assert m, f"chromium gave no result (rc {r.returncode}): {r.stderr[-500:]}"
    return json.loads(m.group(1).replace("&quot;", '"').replace("&lt;", "<").replace("&gt;", ">")
                      .replace("&amp;", "&"))


def pdf_problems(pdf: Path, overlap_frac: float = 0.3) -> list[str]:
    """Clipped or overlapping text on the PDF's pages: words outside their page (pdftotext -bbox-layout), words
    overlapping others by more than ``overlap_frac`` of the smaller one, ink within 2 px of a page edge (the page
    rendered as an image at 40 dpi)."""
    out: list[str] = []
    xml = subprocess.run(["pdftotext", "-bbox-layout", str(pdf), "-"], capture_output=True, text=True,
                         check=True).stdout
    for k, page in enumerate(re.findall(r"<page (.*?)</page>", xml, re.S), 1):
        w = float(re.search(r'width="([\d.]+)"', page).group(1))
        h = float(re.search(r'height="([\d.]+)"', page).group(1))
        boxes = [(float(a), float(b), float(c), float(d), t) for a, b, c, d, t in re.findall(
            r'<word xMin="([\d.-]+)" yMin="([\d.-]+)" xMax="([\d.-]+)" yMax="([\d.-]+)">(.*?)</word>', page)]
        for x0, y0, x1, y1, t in boxes:
            if x0 < -0.5 or y0 < -0.5 or x1 > w + 0.5 or y1 > h + 0.5:
                out.append(f"page {k}: {t!r} outside the page ({x0:.0f}, {y0:.0f}, {x1:.0f}, {y1:.0f})")
        # pdftotext's boxes are the font's full height (about 1.9 em): the glyphs are the middle half of it
        words = [(x0, (y0 + y1) / 2 - 0.25 * (y1 - y0), x1, (y0 + y1) / 2 + 0.25 * (y1 - y0), t)
                 for x0, y0, x1, y1, t in boxes]
        for i in range(len(words)):
            a = words[i]
            for b in words[i + 1:]:
                ix = min(a[2], b[2]) - max(a[0], b[0])
                iy = min(a[3], b[3]) - max(a[1], b[1])
                if ix > 0 and iy > 0:
                    smaller = min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))
                    if smaller > 0 and ix * iy > overlap_frac * smaller:
                        out.append(f"page {k}: {a[4]!r} and {b[4]!r} overlap")
    with tempfile.TemporaryDirectory() as d:
        subprocess.run(["pdftoppm", "-r", "40", "-png", str(pdf), f"{d}/p"], check=True)
        import matplotlib.image as mpimg

        for png in sorted(Path(d).glob("p-*.png")):
            img = mpimg.imread(png)[..., :3]
            ink = img.mean(axis=2) < 0.85
            edges = np.concatenate([ink[:2].ravel(), ink[-2:].ravel(), ink[:, :2].ravel(), ink[:, -2:].ravel()])
            if edges.any():
                out.append(f"{png.stem}: ink on the page's edge (something is cut off)")
    return out
