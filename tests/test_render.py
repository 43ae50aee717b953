"""`vhfi render`: a few frames drawn offscreen (EGL), not blank, one panel per mode."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
from PIL import Image


def test_render_draws_a_panel_per_mode_and_the_frames_are_not_blank(tmp_path):
    out, report = tmp_path / "clip.gif", tmp_path / "clip.json"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    done = subprocess.run([sys.executable, "-m", "vhfi.nodes.cli", "render", "--kp", "1000", "--modes", "zoh,interp",
                           "--duration", "0.02", "--slowdown", "4", "--size", "96", "--workers", "1",
                           "--out", str(out), "--json", str(report)],
                          capture_output=True, text=True, timeout=300, env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    drawn = json.loads(report.read_text())
    assert [r["mode"] for r in drawn["runs"]] == ["zoh", "interp"]
    clip = Image.open(out)
    assert clip.size == (2 * 96, 96) and drawn["frames"] == 3  # every 10 ms (25 fps, 4x slower): 0, 10, 20 ms
    durations_ms = []
    for i in range(clip.n_frames):  # the encoder merges frames that look alike; their time adds up
        clip.seek(i)
        durations_ms.append(clip.info["duration"])
    assert sum(durations_ms) == 3 * 40
    clip.seek(clip.n_frames - 1)
    pixels = np.asarray(clip.convert("RGB"), dtype=float)
    for panel in (pixels[20:, :96], pixels[20:, 96:]):  # below the label, which alone would pass for content
        lit = (panel.max(axis=2) > 60).mean()
        assert 0.03 < lit < 0.9, lit  # the lit robot covers part of the panel: neither blank nor one colour
