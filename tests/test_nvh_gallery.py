"""The NVH gallery (examples/nvh_gallery.py) runs with small settings and draws every figure the
README links: each image exists, is a real figure (size, many colours, not blank) and is linked."""
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "examples" / "nvh_gallery.py"
IMAGES = ROOT / "docs" / "images" / "nvh"


def _non_trivial(path: Path) -> bool:
    from matplotlib.image import imread
    img = imread(path)[..., :3]
    colours = np.unique((img.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
    return path.stat().st_size > 20_000 and img.std() > 0.05 and len(colours) > 50


def test_gallery_quick_run_draws_every_linked_figure(tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", str(tmp_path)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    made = sorted(p.name for p in tmp_path.glob("*.png"))
    assert made == sorted(p.name for p in IMAGES.glob("*.png"))         # the committed set, all of it
    for name in made:
        assert _non_trivial(tmp_path / name), name
    linked = set(re.findall(r"docs/images/nvh/([\w.]+\.png)", (ROOT / "README.md").read_text()))
    assert linked == set(made)
    assert all(_non_trivial(IMAGES / name) for name in linked)


def test_gallery_refuses_an_unknown_figure(tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), "--only", "nyquist", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "nyquist" in r.stderr.strip().splitlines()[-1]
