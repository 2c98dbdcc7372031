"""The command as users run it (a real process): a user error is one line on stderr, no traceback, exit 2."""

import os
import subprocess
import sys
from pathlib import Path


def test_a_user_error_prints_one_line_without_a_traceback(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text('[shot]\nframe_end = "48"\n[[character]]\ncycle = "idle"\n')
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])}
    done = subprocess.run([sys.executable, "-m", "crowd", "validate", str(scene)], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"crowd validate: error: {scene}: shot.frame_end: expected an integer, got a string '48'"]
    assert done.stdout == ""
