"""``crowd preview --follow``: frames are rendered while a shot runs in another process, and each one is the
image a preview of the finished cache gives for that frame."""

import subprocess
import sys
import time

import numpy as np
import pytest

from .shot_assets import write_blob_library

SCENE = """
[shot]
name = "follow"
frame_end = 10

[solver]
precision = "f64"
threads = 1
cache = "{cache}"

[defaults]
asset = "{asset}"
edge_length = 0.12

[[character]]
name = "a"
cycle = "sway"
velocity = [0.0, 0.0, 0.8]

[[collider]]
kind = "plane"

[output]
checkpoint_every = 0
"""

def _read_png(path):
    import imageio.v2 as imageio

    return np.asarray(imageio.imread(path))


def test_follow_renders_frames_while_the_shot_runs(tmp_path, taichi_f64):
    from crowd.render.follow import follow_preview

    write_blob_library(tmp_path / "blob")
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE.format(cache=tmp_path / "cache", asset=tmp_path / "blob"))
    out = tmp_path / "out"
    run = subprocess.Popen([sys.executable, "-m", "crowd", "--quiet", "run", str(scene), "-o", str(out)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seen = []  # (frame, the cache complete when that frame was written, the run still going)
    try:
        summary = follow_preview(out / "shot.h5", tmp_path / "live", width=160, height=120,
                                 eye=(2.5, 1.5, 3.0), target=(0.0, 0.4, 0.5), poll=0.2, timeout=240.0,
                                 on_frame=lambda f, p, c: seen.append((f, c, run.poll() is None)))
    finally:
        _, stderr = run.communicate(timeout=300)
    assert run.returncode == 0, stderr
    assert summary["stopped"] == "complete" and summary["complete"]
    assert summary["frames"] == list(range(1, 11))
    # frames were shown before the shot finished: the first ones while the cache was incomplete and the
    # simulating process alive
    assert seen[0][1] is False and seen[0][2] is True, seen
    # each followed frame is exactly the preview of the finished cache, same camera and ground
    from crowd.render.follow import follow_bounds
    from crowd.render.preview import make_camera, render_frames
    from crowd.render.shot_scene import ShotFrames

    with ShotFrames(out / "shot.h5") as frames:
        bounds = follow_bounds(frames)
        camera = make_camera(bounds, 160, 120, eye=(2.5, 1.5, 3.0), target=(0.0, 0.4, 0.5))
        for frame, after, _ in render_frames(frames, range(1, 11), width=160, height=120, camera=camera,
                                             bounds=bounds):
            assert np.array_equal(_read_png(tmp_path / "live" / f"frame_{frame:04d}.png"), after), frame
    assert np.array_equal(_read_png(tmp_path / "live" / "latest.png"), after)
    # following a finished shot into a movie renders every frame at once and finishes the movie
    movie = follow_preview(out / "shot.h5", tmp_path / "live.mp4", width=160, height=120, poll=0.05, timeout=5.0)
    assert movie["stopped"] == "complete" and movie["frames"] == list(range(1, 11))
    import imageio.v2 as imageio

    with imageio.get_reader(tmp_path / "live.mp4") as reader:
        decoded = [frame for frame in reader]
    assert len(decoded) == 10 and decoded[0].shape == (120, 160, 3)
    assert not list(tmp_path.glob(".*partial*"))
    # the character moves: not every frame is the same image
    assert not np.array_equal(_read_png(tmp_path / "live" / "frame_0001.png"), after)


def test_follow_stops_with_a_clear_error_when_no_cache_appears(tmp_path, capsys):
    from crowd.cli import main

    missing = tmp_path / "never" / "shot.h5"
    started = time.monotonic()
    assert main(["preview", str(missing), "--follow", "-o", str(tmp_path / "live.png"), "--poll", "0.05",
                 "--timeout", "0.3"]) == 2
    assert time.monotonic() - started < 30
    err = capsys.readouterr().err
    assert "--follow" in err and str(missing) in err and "not found" in err
    assert not (tmp_path / "live.png").exists()


@pytest.mark.parametrize("extra, message", [(["--still", "3"], "not with --still"),
                                            (["--poll", "0"], "--poll: expected seconds > 0")])
def test_follow_option_errors(tmp_path, capsys, extra, message):
    from crowd.cli import main

    assert main(["preview", str(tmp_path / "shot.h5"), "--follow", "-o", str(tmp_path / "x"), *extra]) == 2
    assert message in capsys.readouterr().err
