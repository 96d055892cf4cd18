"""A non-editable install works from any directory: the RIENet presets and weights are package data."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_non_editable_install_loads_presets_and_shipped_weights(tmp_path):
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index", "-q",
                    "--target", str(site), str(REPO)], check=True, timeout=600, capture_output=True, cwd=tmp_path)
    code = (
        "import registration\n"
        "from registration import get_registrar, load_rienet_config\n"
        "c = load_rienet_config('fast')\n"
        "r = get_registrar(c)\n"
        "print(registration.__file__)\n"
        "print(c.emb_dims, load_rienet_config('paper').emb_dims, sum(p.numel() for p in r.model.parameters()))\n"
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run = subprocess.run([sys.executable, "-c", code], env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
                         capture_output=True, text=True, timeout=300, cwd=elsewhere)
    assert run.returncode == 0, run.stderr[-2000:]
    where, sizes = run.stdout.strip().splitlines()
    assert where.startswith(str(site))  # the installed copy, not the checkout
    assert sizes.split()[:2] == ["96", "512"]
