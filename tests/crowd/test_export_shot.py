"""Export of a real (short) crowd shot: ``crowd run`` then ``crowd export`` to USD and a PLY sequence; the
exported surfaces are the cache's, the ground plane's quad lies under the crowd, and the stage validates."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crowd.cli import main
from crowd.scene import read_scene
from crowd.shot_cache import read_shot_cache

SCENE = Path(__file__).parents[2] / "examples" / "ring_push.toml"

READER = r"""
import json, sys
import numpy as np
from pxr import Usd, UsdGeom, UsdValidation
stage = Usd.Stage.Open(sys.argv[1])
validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
out = {"errors": [e.GetErrorAsString() for e in UsdValidation.ValidationContext(validators).Validate(stage)],
       "range": [stage.GetStartTimeCode(), stage.GetEndTimeCode()], "points": {}, "plane": None}
for prim in stage.Traverse():
    if prim.IsA(UsdGeom.Mesh):
        mesh = UsdGeom.Mesh(prim)
        if prim.GetCustomDataByKey("crowdsim:collider") == "plane":
            out["plane"] = np.asarray(mesh.GetPointsAttr().Get(), float).tolist()
        else:
            attr = mesh.GetPointsAttr()
            out["points"][prim.GetCustomDataByKey("crowdsim:name")] = [
                np.asarray(attr.Get(t), np.float32).tolist() for t in attr.GetTimeSamples()]
print(json.dumps(out))
"""


@pytest.mark.slow
def test_real_shot_exports_to_usd_and_ply(tmp_path, tmp_path_factory, capsys, taichi_f64):
    import meshio

    pytest.importorskip("pxr")
    first = read_scene(SCENE).shot.frame_start
    cache_dir = tmp_path_factory.getbasetemp() / "example-cache"  # shared with test_examples: meshed once
    run = tmp_path / "run"
    assert main(["run", str(SCENE), "-o", str(run), "--cache-dir", str(cache_dir), "--threads", "2",
                 "--precision", "f64", "--frame-end", str(first + 2)]) == 0
    shot = read_shot_cache(run / "shot.h5")
    assert shot["complete"] and shot["frames_done"] == 3
    assert main(["export", str(run / "shot.h5"), "-o", str(tmp_path / "shot.usdc")]) == 0
    assert main(["export", str(run), "-o", str(tmp_path / "ply"), "--format", "ply", "--frame-start",
                 str(first + 2)]) == 0
    capsys.readouterr()
    result = subprocess.run([sys.executable, "-c", READER, str(tmp_path / "shot.usdc")], check=True,
                            capture_output=True, text=True, timeout=120)
    stage = json.loads(result.stdout)
    assert stage["errors"] == [] and stage["range"] == [first, first + 2]
    assert set(stage["points"]) == set(shot["characters"])
    lowest = np.inf
    for name, character in shot["characters"].items():
        assert np.array_equal(np.array(stage["points"][name], np.float32), character["points"]), name
        mesh = meshio.read(tmp_path / "ply" / f"{name}.{first + 2:04d}.ply")
        assert np.array_equal(mesh.points, character["points"][2]), name
        assert np.array_equal(mesh.cells_dict["triangle"], character["faces"]), name
        lowest = min(lowest, float(character["points"][:, :, 1].min()))
    # The ground plane (y = 0) as a quad under every character: y = 0 and the crowd's x/z range inside it.
    plane = np.array(stage["plane"])
    assert np.allclose(plane[:, 1], 0.0) and lowest > -0.05
    crowd = np.concatenate([c["points"].reshape(-1, 3) for c in shot["characters"].values()])
    assert (plane[:, [0, 2]].min(axis=0) < crowd[:, [0, 2]].min(axis=0)).all()
    assert (plane[:, [0, 2]].max(axis=0) > crowd[:, [0, 2]].max(axis=0)).all()
