"""The `crowd` command line: the demo shot end to end (outputs read back and checked), and its errors."""

import json

import numpy as np
import pytest

from crowd.cli import main
from crowd.outputs import read_obj, write_obj


def test_demo_writes_readable_frames_and_a_summary(tmp_path, taichi_f64, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--frames", "3"]) == 0
    printed = capsys.readouterr().out
    assert "crowd demo: jelly_figure" in printed and str(out) in printed
    summary = json.loads((out / "summary.json").read_text())
    frames = sorted(out.glob("surface_*.obj"))
    assert [f.name for f in frames] == ["surface_0001.obj", "surface_0002.obj", "surface_0003.obj"]
    first_v, first_f = read_obj(frames[0])
    last_v, last_f = read_obj(frames[-1])
    assert np.array_equal(first_f, last_f) and first_f.max() < len(first_v)
    # Falling at 2 m/s from 0.25 m: after 2 frames (1/12 s) the body has dropped by about v t + g t^2 / 2.
    t = 2.0 / 24.0
    drop = first_v[:, 1].min() - last_v[:, 1].min()
    assert drop == pytest.approx(2.0 * t + 0.5 * 9.81 * t * t, rel=0.05)
    assert summary["frames"] == 3 and summary["tets"] > 1000 and summary["max_inverted_tets"] == 0
    assert summary["lowest_vertex_y"] >= 0.0


def test_demo_refuses_to_overwrite_and_checks_arguments(tmp_path, taichi_f64, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("earlier work")
    assert main(["demo", "-o", str(out), "--frames", "3"]) == 2
    err = capsys.readouterr().err
    assert "already holds files" in err and "--overwrite" in err and "Traceback" not in err
    assert (out / "keep.txt").read_text() == "earlier work"
    assert main(["demo", "-o", str(tmp_path / "x"), "--frames", "1"]) == 2
    assert "--frames" in capsys.readouterr().err


def test_obj_round_trip_and_refuses_non_finite(tmp_path):
    v = np.random.default_rng(0).standard_normal((5, 3))
    f = np.array([[0, 1, 2], [2, 3, 4]])
    write_obj(tmp_path / "a.obj", v, f)
    v2, f2 = read_obj(tmp_path / "a.obj")
    np.testing.assert_allclose(v2, v, rtol=1e-6)
    assert np.array_equal(f2, f)
    v[1, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        write_obj(tmp_path / "b.obj", v, f)
    assert not (tmp_path / "b.obj").exists()
