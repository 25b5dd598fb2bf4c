"""Every line of the README's command block runs as written in a fresh folder (exit 0), with the slow studies
(the realistic_leo design and its flight take minutes; CI runs them after the default run)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    """The command block after "The examples use": one command per line, continuations joined, comments cut."""
    text = (REPO / "README.md").read_text()
    start = text.index("```sh", text.index("The examples use"))
    block = text[start + 5:text.index("```", start + 5)]
    cmds, cur = [], ""
    for raw in block.splitlines():
        line = raw.split("  #")[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if not line.strip():
            continue
        if cur:
            cur += " " + line.strip()
        else:
            cur = line.strip()
        if cur.endswith("\\"):
            cur = cur[:-1].rstrip()
            continue
        cmds.append(cur)
        cur = ""
    return cmds


def _run_all(tmp_path: Path) -> list[str]:
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    ran = []
    for cmd in readme_commands():
        r = subprocess.run(cmd, shell=True, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, f"README line failed (exit {r.returncode}): {cmd}\n{r.stderr[-2000:]}"
        ran.append(cmd)
    return ran


def test_readme_block_is_parsed():
    cmds = readme_commands()
    assert len(cmds) >= 20 and all(c.startswith(("calibopt ", "python -m calibopt")) for c in cmds), cmds
    assert not [c for c in cmds if "[" in c or "<" in c], "usage syntax in a line meant to run as written"


@pytest.mark.slow
def test_every_readme_line_runs_in_a_fresh_folder(tmp_path):
    ran = _run_all(tmp_path)
    assert len(ran) == len(readme_commands())
    for made in ("reports/fig3/corrections.csv", "gs.csv", "upload/corrections.csv", "noise.yaml", "adev.png",
                 "tutorial.ipynb", "reports/fig3_estimate/report.html", "est.json",
                 "reports/realistic_leo_design/design.json", "maneuver.csv", "maneuver.aem", "id.json",
                 "reports/leo_designed/corrections.csv", "reports/leo_replan/design.json",
                 "reports/leo_adaptive/results.json"):
        assert (tmp_path / made).is_file(), made
