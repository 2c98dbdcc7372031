"""The content-hashed cache of extended cycles: an entry reads back bit for bit what computing gives, a
change to anything the extension depends on (frames, fps, the mesh) makes a new entry, and a damaged entry
is computed again with a warning."""

import warnings

import numpy as np
import pytest

from crowd.assets import AssetCycle, cached_asset_cycle, cycle_key, load_asset

from .shot_assets import write_blob_library


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cycle_cache")
    write_blob_library(folder / "blob", frames=6)
    return load_asset(str(folder / "blob"), edge_length=0.12, cache_dir=folder / "cache"), folder


def _same(a: AssetCycle, b: AssetCycle):
    for name in ("surface_frames", "tet_frames", "rest_stretch"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert (a.name, a.fps, a.loop, a.inverted_tets) == (b.name, b.fps, b.loop, b.inverted_tets)


def test_cached_entry_is_bitwise_the_computed_cycle(asset, tmp_path):
    asset, _ = asset
    cycle = asset.library.cycle("sway")
    fresh = AssetCycle.compute(asset.character, cycle, log_clamp=np.log(2.0))
    written = cached_asset_cycle(asset.character, cycle, log_clamp=np.log(2.0), cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    read = cached_asset_cycle(asset.character, cycle, log_clamp=np.log(2.0), cache_dir=tmp_path)
    _same(fresh, written)
    _same(fresh, read)
    # the asset's own cache is used by Asset.cycle
    _same(fresh, asset.cycle("sway"))


def test_key_follows_every_input(asset):
    import dataclasses

    asset, _ = asset
    character, cycle = asset.character, asset.library.cycle("sway")
    key = cycle_key(character, cycle, log_clamp=0.5)
    frames = cycle.frames.copy()
    frames[3, 10, 1] += 1e-9
    moved = dataclasses.replace(character, mesh=type(character.mesh)(character.mesh.vertices * (1 + 1e-12),
                                                                     character.mesh.tets))
    others = [cycle_key(character, dataclasses.replace(cycle, frames=frames), log_clamp=0.5),
              cycle_key(character, dataclasses.replace(cycle, fps=25.0), log_clamp=0.5),
              cycle_key(character, dataclasses.replace(cycle, loop=not cycle.loop), log_clamp=0.5),
              cycle_key(character, cycle, log_clamp=0.4), cycle_key(moved, cycle, log_clamp=0.5)]
    assert len({key, *others}) == 6
    assert cycle_key(dataclasses.replace(character, name="renamed"), cycle, log_clamp=0.5) == key


def test_damaged_entry_is_recomputed_with_a_warning(asset, tmp_path):
    asset, _ = asset
    cycle = asset.library.cycle("sway")
    first = cached_asset_cycle(asset.character, cycle, log_clamp=0.7, cache_dir=tmp_path)
    (entry,) = tmp_path.glob("*.npz")
    entry.write_bytes(entry.read_bytes()[:1000])
    with pytest.warns(RuntimeWarning, match="cycle cache .*cannot read"):
        again = cached_asset_cycle(asset.character, cycle, log_clamp=0.7, cache_dir=tmp_path)
    _same(first, again)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _same(first, cached_asset_cycle(asset.character, cycle, log_clamp=0.7, cache_dir=tmp_path))


@pytest.mark.parametrize("damage", ["nan", "flipped"])
def test_entry_with_bad_values_is_recomputed_with_a_warning(asset, tmp_path, damage):
    """A readable entry whose values are not what computing gives (a NaN, a rest stretch of negative
    determinant) is computed again: the shot blends these every substep without checking them again."""
    asset, _ = asset
    cycle = asset.library.cycle("sway")
    first = cached_asset_cycle(asset.character, cycle, log_clamp=0.6, cache_dir=tmp_path)
    (entry,) = tmp_path.glob("*.npz")
    with np.load(entry) as data:
        arrays = {name: data[name].copy() for name in data.files}
    if damage == "nan":
        arrays["tet_frames"][2, 5, 1] = np.nan
    else:
        arrays["rest_stretch"][1, 3] = -arrays["rest_stretch"][1, 3]
    np.savez(entry, **arrays)
    with pytest.warns(RuntimeWarning, match="cycle cache .*not finite or a rest stretch is not positive"):
        again = cached_asset_cycle(asset.character, cycle, log_clamp=0.6, cache_dir=tmp_path)
    _same(first, again)
