"""Cycle libraries: discovery, laziness, the manifest and its errors (with line numbers), the rest surface and
its conversion, and seeded weighted choice."""

import numpy as np
import pytest

from cycles import Cycle, CycleLibrary, write_cycle
from cycles import library as library_module

from .shapes import icosphere

# chi-square quantile at p = 0.999 for 3 degrees of freedom (scipy.stats.chi2.ppf(0.999, 3)), written out so
# the test needs no scipy: a correct sampler stays below it for 99.9% of seeds.
CHI2_3_DOF_999 = 16.266


def write_rest_obj(path, vertices, faces):
    """A plain OBJ written here, not by cycles, with round-trip precision."""
    with open(path, "w") as file:
        file.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in vertices)
        file.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)


def make_cycle(vertices, faces, *, frame_count, fps, loop, name, amplitude):
    phase = 2.0 * np.pi * np.arange(frame_count) / frame_count
    frames = vertices[None] + amplitude * np.sin(phase)[:, None, None] * vertices[None]
    return Cycle(vertices, faces, frames.astype(np.float32), fps=fps, loop=loop, name=name)


@pytest.fixture
def sphere():
    return icosphere(subdivisions=1)


@pytest.fixture
def folder(tmp_path, sphere):
    """rest.obj, walk.npz (30 fps loop), idle.h5 (24 fps non-loop), wave.####.obj (3 frames), notes.txt."""
    vertices, faces = sphere
    write_rest_obj(tmp_path / "rest.obj", vertices, faces)
    write_cycle(tmp_path / "walk.npz", make_cycle(vertices, faces, frame_count=4, fps=30.0, loop=True,
                                                  name="stored walk", amplitude=0.05))
    write_cycle(tmp_path / "idle.h5", make_cycle(vertices, faces, frame_count=5, fps=24.0, loop=False,
                                                 name="stored idle", amplitude=0.01))
    write_cycle(tmp_path / "wave.####.obj", make_cycle(vertices, faces, frame_count=3, fps=1.0, loop=True,
                                                       name="wave", amplitude=0.1))
    (tmp_path / "notes.txt").write_text("not a cycle\n")
    return tmp_path


def write_manifest(folder, text):
    path = folder / "library.toml"
    path.write_text(text)
    return path


def marked_line(text, marker="# here"):
    """The 1-based line holding marker: the tests state the expected line in the manifest itself."""
    (line,) = [i + 1 for i, row in enumerate(text.splitlines()) if marker in row]
    return line


# --- discovery and laziness ------------------------------------------------------------------------------

def test_discovery_without_manifest(folder, sphere):
    library = CycleLibrary.open(folder, fps=12.0)
    assert library.names == ("idle", "walk", "wave")
    assert library.manifest_path is None and library.tags == ()
    for name in library.names:
        entry = library.entry(name)
        assert (entry.name, entry.weight, entry.tags, entry.loop, entry.line) == (name, 1.0, (), None, None)
    assert library.entry("wave").file == folder / "wave.####.obj" and library.entry("wave").fps == 12.0
    assert library.entry("walk").file == folder / "walk.npz" and library.entry("walk").fps is None
    walk = library.cycle("walk")
    assert (walk.name, walk.fps, walk.loop, walk.frame_count) == ("walk", 30.0, True, 4)
    idle = library.cycle("idle")
    assert (idle.name, idle.fps, idle.loop, idle.frame_count) == ("idle", 24.0, False, 5)
    wave = library.cycle("wave")
    assert (wave.name, wave.fps, wave.frame_count) == ("wave", 12.0, 3)
    assert library.cycle("walk") is walk  # cached
    np.testing.assert_array_equal(library.rest_vertices, sphere[0])
    np.testing.assert_array_equal(library.rest_faces, sphere[1])
    assert library.vertex_count == len(sphere[0])
    library.validate()


def test_open_reads_no_animation(folder, monkeypatch):
    (folder / "walk.npz").write_bytes(b"not an npz archive")
    calls = []
    monkeypatch.setattr(library_module, "read_cycle", lambda *args, **kwargs: calls.append(args))
    library = CycleLibrary.open(folder, fps=12.0)
    assert library.names == ("idle", "walk", "wave") and library.entry("walk").weight == 1.0
    assert calls == []


def test_corrupt_file_fails_only_when_read(folder):
    (folder / "walk.npz").write_bytes(b"not an npz archive")
    library = CycleLibrary.open(folder, fps=12.0)
    assert "walk" in library.names
    with pytest.raises(ValueError, match=str(folder / "walk.npz")):
        library.cycle("walk")
    assert library.cycle("idle").frame_count == 5
    with pytest.raises(KeyError, match="no cycle named 'run'.*idle, walk, wave"):
        library.entry("run")


def test_sequence_without_frame_rate_is_an_error(folder):
    with pytest.raises(ValueError, match=r"wave\.####\.obj: an OBJ/PLY sequence stores no frame rate"):
        CycleLibrary.open(folder)


def test_duplicate_names_without_manifest(folder, sphere):
    write_cycle(folder / "walk.h5", make_cycle(*sphere, frame_count=2, fps=30.0, loop=True, name="w",
                                               amplitude=0.0))
    with pytest.raises(ValueError, match="walk.h5 and walk.npz are both named 'walk'"):
        CycleLibrary.open(folder, fps=12.0)


def test_bad_vertex_count_without_manifest(folder):
    vertices, faces = icosphere(subdivisions=0)
    write_cycle(folder / "small.npz", make_cycle(vertices, faces, frame_count=2, fps=30.0, loop=True,
                                                 name="small", amplitude=0.1))
    library = CycleLibrary.open(folder, fps=12.0)
    with pytest.raises(ValueError, match=r"small\.npz: 12 vertices, expected 42 \(rest\.obj\)"):
        library.cycle("small")


# --- rest surface --------------------------------------------------------------------------------------------

def test_missing_rest_surface(folder):
    (folder / "rest.obj").unlink()
    with pytest.raises(ValueError, match="no rest surface, expected one of rest.obj, rest.ply"):
        CycleLibrary.open(folder, fps=12.0)


def test_two_rest_surfaces(folder, sphere):
    write_cycle(folder / "rest_#.ply", make_cycle(*sphere, frame_count=2, fps=1.0, loop=True, name="r",
                                                  amplitude=0.0))
    (folder / "rest_1.ply").rename(folder / "rest.ply")
    (folder / "rest_2.ply").unlink()
    with pytest.raises(ValueError, match="both rest.obj and rest.ply found, expected exactly one"):
        CycleLibrary.open(folder, fps=12.0)
    (folder / "rest.obj").unlink()
    assert CycleLibrary.open(folder, fps=12.0).rest_file == folder / "rest.ply"


def test_rest_surface_converted_like_the_cycles(folder, sphere):
    library = CycleLibrary.open(folder, up_axis="z", scale=0.01, fps=12.0)
    x, y, z = sphere[0].T
    np.testing.assert_array_equal(library.rest_vertices, np.stack([x, z, -y], axis=1) * 0.01)
    # walk.npz stores the same rest surface, so read_cycle's conversion must give the same numbers.
    np.testing.assert_array_equal(library.cycle("walk").rest_vertices, library.rest_vertices)
    assert not library.rest_vertices.flags.writeable


def test_inside_out_rest_surface_is_flipped(folder, sphere):
    write_rest_obj(folder / "rest.obj", sphere[0], sphere[1][:, ::-1])
    with pytest.warns(UserWarning, match="rest.obj: the rest surface is inside out"):
        library = CycleLibrary.open(folder, fps=12.0)
    np.testing.assert_array_equal(np.sort(library.rest_faces, axis=1), np.sort(sphere[1], axis=1))
    corners = library.rest_vertices[library.rest_faces]
    volume = np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6.0
    assert volume > 0.0  # outward again (the sphere is centred on the origin)


# --- manifest ------------------------------------------------------------------------------------------------

MANIFEST = """\
# crowd guy
fps = 10

[[cycle]]
name = "stroll"
file = "walk.npz"
tags = ["gait", "calm"]
weight = 3
fps = 15.5
loop = false

[[cycle]]  # here
name = "hello"
file = "wave.####.obj"
tags = ["gesture"]
"""


def test_manifest_applies_tags_weights_fps_and_loop(folder):
    manifest = write_manifest(folder, MANIFEST)
    library = CycleLibrary.open(folder)
    assert library.manifest_path == manifest
    assert library.names == ("hello", "stroll")  # idle.h5 is not listed, so it is not in the library
    assert library.tags == ("calm", "gait", "gesture")
    stroll = library.entry("stroll")
    assert (stroll.file, stroll.tags, stroll.weight, stroll.fps, stroll.loop, stroll.line) == (
        folder / "walk.npz", ("calm", "gait"), 3.0, 15.5, False, 4)
    hello = library.entry("hello")
    assert (hello.weight, hello.fps, hello.loop, hello.line) == (1.0, 10.0, None, marked_line(MANIFEST))
    cycle = library.cycle("stroll")
    assert (cycle.name, cycle.fps, cycle.loop) == ("stroll", 15.5, False)
    assert library.cycle("hello").fps == 10.0
    # An explicit frame rate takes the place of the manifest's top-level one.
    assert CycleLibrary.open(folder, fps=25.0).cycle("hello").fps == 25.0


ENTRY = '[[cycle]]\nname = "stroll"\nfile = "walk.npz"\n'
ERROR_CASES = {
    "unknown key": (ENTRY + "wieght = 2  # here\n", "unknown key 'wieght', expected one of name, file"),
    "unknown top-level key": ('speed = 3  # here\n' + ENTRY, "unknown top-level key 'speed'"),
    "unknown table": (ENTRY + "[settings]  # here\nx = 1\n", "unknown top-level key 'settings'"),
    "unknown sub-table": (ENTRY + "[cycle.extra]  # here\nx = 1\n", "unknown key 'extra'"),
    "tags not a list": (ENTRY + 'tags = "gait"  # here\n', "tags must be a list of non-empty strings"),
    "weight zero": (ENTRY + "weight = 0  # here\n", "weight must be a finite number > 0, got 0"),
    "weight negative": (ENTRY + "weight = -1.5  # here\n", "weight must be a finite number > 0, got -1.5"),
    "weight a string": (ENTRY + 'weight = "2"  # here\n', "weight must be a finite number > 0"),
    "fps zero": (ENTRY + "fps = 0.0  # here\n", r"fps must be a finite number > 0 \[1/s\]"),
    "top-level fps": ('fps = "fast"  # here\n' + ENTRY, r"fps must be a finite number > 0 \[1/s\]"),
    "loop a string": (ENTRY + 'loop = "yes"  # here\n', "loop must be true or false"),
    "name not a string": ('[[cycle]]\nname = 3  # here\nfile = "walk.npz"\n', "name must be a non-empty string"),
    "missing file key": (ENTRY + '\n[[cycle]]  # here\nname = "idle"\n', "missing required key 'file'"),
    "duplicate name": (ENTRY + '[[cycle]]\nfile = "idle.h5"\nname = "stroll"  # here\n',
                       "duplicate name 'stroll' \\(first at line 2\\)"),
    "missing file": (ENTRY + '[[cycle]]\nname = "run"\nfile = "run.npz"  # here\n', "run.npz: file not found"),
    "no frame files": (ENTRY + "[[cycle]]\nname = 'jog'\n'file' = 'jog.####.obj'  # here\nfps = 24\n",
                       "no files match the frame pattern"),
    "unknown format": (ENTRY + '[[cycle]]\nname = "pic"\nfile = "notes.txt"  # here\n',
                       "unknown cycle format '.txt'"),
    "sequence without fps": (ENTRY + '[[cycle]]\nname = "hello"\nfile = "wave.####.obj"  # here\n',
                             "an OBJ/PLY sequence stores no frame rate"),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_manifest_errors_name_path_and_line(folder, case):
    text, expected = ERROR_CASES[case]
    manifest = write_manifest(folder, text)
    with pytest.raises(ValueError, match=expected) as error:
        CycleLibrary.open(folder)
    assert f"{manifest}:{marked_line(text)}:" in str(error.value)


def test_manifest_lists_every_problem(folder):
    text = ('[[cycle]]\nname = "a"\nfile = "walk.npz"\nweight = -1  # here\n'
            '[[cycle]]\nname = "b"\nfile = "walk.npz"\nloop = 1  # there\n')
    manifest = write_manifest(folder, text)
    with pytest.raises(ValueError, match="2 problems") as error:
        CycleLibrary.open(folder)
    assert f"{manifest}:{marked_line(text)}: [[cycle]] entry 1 ('a'): weight" in str(error.value)
    assert f"{manifest}:{marked_line(text, '# there')}: [[cycle]] entry 2 ('b'): loop" in str(error.value)


def test_invalid_toml_names_the_manifest(folder):
    manifest = write_manifest(folder, '[[cycle]]\nname = "a\n')
    with pytest.raises(ValueError, match=rf"{manifest}: not a valid TOML file.*line 2"):
        CycleLibrary.open(folder)


def test_manifest_bad_vertex_count_names_the_line(folder):
    vertices, faces = icosphere(subdivisions=0)
    write_cycle(folder / "small.npz", make_cycle(vertices, faces, frame_count=2, fps=30.0, loop=True,
                                                 name="small", amplitude=0.1))
    text = ENTRY + '\n[[cycle]]\nname = "tiny"\nfile = "small.npz"  # here\n'
    manifest = write_manifest(folder, text)
    library = CycleLibrary.open(folder)  # opening reads no animation, so it cannot see the vertex count
    with pytest.raises(ValueError) as error:
        library.cycle("tiny")
    message = str(error.value)
    assert message.startswith(f"{manifest}:{marked_line(text)}: cycle 'tiny': ")
    assert f"{folder / 'small.npz'}: 12 vertices, expected 42 (rest.obj)" in message


def test_validate_lists_all_problems(folder):
    vertices, faces = icosphere(subdivisions=0)
    write_cycle(folder / "small.npz", make_cycle(vertices, faces, frame_count=2, fps=30.0, loop=True,
                                                 name="small", amplitude=0.1))
    (folder / "idle.h5").write_bytes(b"garbage")
    library = CycleLibrary.open(folder, fps=12.0)
    with pytest.raises(ValueError, match="2 of 4 cycles are invalid") as error:
        library.validate()
    message = str(error.value)
    assert "small.npz: 12 vertices, expected 42" in message and f"{folder / 'idle.h5'}: " in message
    assert "walk" in library._cycles and "wave" in library._cycles  # the valid ones were read and cached


# --- choice --------------------------------------------------------------------------------------------------

CHOICE_MANIFEST = """\
[[cycle]]
name = "a"
file = "walk.npz"
tags = ["gait", "calm"]
weight = 1
[[cycle]]
name = "b"
file = "walk.npz"
tags = ["gait"]
weight = 2
[[cycle]]
name = "c"
file = "walk.npz"
tags = ["gait", "hurt"]
weight = 3
[[cycle]]
name = "d"
file = "walk.npz"
tags = ["gesture"]
weight = 4
"""


@pytest.fixture
def choice_library(folder):
    write_manifest(folder, CHOICE_MANIFEST)
    return CycleLibrary.open(folder)


def test_choose_is_deterministic_per_seed(choice_library):
    first = choice_library.choose(50, seed=7)
    assert first == choice_library.choose(50, seed=7)
    assert first != choice_library.choose(50, seed=8)
    assert set(first) <= {"a", "b", "c", "d"} and len(first) == 50
    assert choice_library.choose(0, seed=7) == []


def test_choose_follows_the_documented_algorithm(choice_library):
    u = np.random.default_rng(123).random(400)
    cdf = np.cumsum([1.0, 2.0, 3.0, 4.0]) / 10.0
    expected = [("a", "b", "c", "d")[i] for i in np.searchsorted(cdf, u, side="right")]
    assert choice_library.choose(400, seed=123) == expected


def test_choose_respects_tags(choice_library):
    assert set(choice_library.choose(300, seed=1, tags="gait")) == {"a", "b", "c"}
    assert set(choice_library.choose(300, seed=1, tags=["gait"], exclude_tags=["hurt"])) == {"a", "b"}
    assert set(choice_library.choose(300, seed=1, tags=["gait", "calm"])) == {"a"}
    assert set(choice_library.choose(300, seed=1, exclude_tags="gait")) == {"d"}
    with pytest.raises(ValueError, match=r"no cycle has all of tags \['run'\] and none of \[\]; "
                                         r"available tags: calm, gait, gesture, hurt"):
        choice_library.choose(3, seed=1, tags="run")
    with pytest.raises(ValueError, match=r"all of tags \['calm'\] and none of \['gait'\]"):
        choice_library.choose(3, seed=1, tags="calm", exclude_tags="gait")


def test_choose_frequencies_match_the_weights(choice_library):
    draw_count = 20_000
    names = choice_library.choose(draw_count, seed=2024)
    observed = np.array([names.count(name) for name in "abcd"], dtype=np.float64)
    expected = draw_count * np.array([1.0, 2.0, 3.0, 4.0]) / 10.0
    chi2 = float(((observed - expected) ** 2 / expected).sum())
    assert chi2 < CHI2_3_DOF_999, (observed, expected)
    # The statistic can fail: equal weights, the most likely wrong sampler, score far above the bound.
    uniform = np.full(4, draw_count / 4.0)
    assert float(((uniform - expected) ** 2 / expected).sum()) > 100 * CHI2_3_DOF_999
    # Among the tagged subset the weights are renormalised: a, b, c in 1 : 2 : 3.
    subset = choice_library.choose(draw_count, seed=5, tags="gait")
    observed = np.array([subset.count(name) for name in "abc"], dtype=np.float64)
    expected = draw_count * np.array([1.0, 2.0, 3.0]) / 6.0
    assert float(((observed - expected) ** 2 / expected).sum()) < 13.816  # chi2(2 dof) at p = 0.999


def test_choose_rejects_bad_arguments(choice_library):
    with pytest.raises(ValueError, match="count must be an integer >= 0"):
        choice_library.choose(-1, seed=1)
    with pytest.raises(ValueError, match="seed must be given"):
        choice_library.choose(3, seed=None)
