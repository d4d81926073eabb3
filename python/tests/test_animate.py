"""`flexjoint.animate`: the runner's arm.gif of a run Python holds, and its inline display in a
notebook (an object with `_repr_html_`, the GIF embedded; no IPython needed)."""

import base64
import re

import pytest

flexjoint = pytest.importorskip("flexjoint", reason="install the package: pip install python/flexjoint")

# The reference loop over 0.5 s with one push: 0 to 0.499 s every 40 ms at 25 fps, 13 frames.
SHORT = {
    "name": "short",
    "backend": "reference",
    "duration": 0.5,
    "push": [{"start": 0.1, "end": 0.3, "force": [3.0, 0.0], "ramp": 0.05}],
}


@pytest.fixture(scope="module")
def run():
    return flexjoint.run(SHORT)


def test_animate_writes_the_runners_gif(run, tmp_path):
    path = tmp_path / "arm.gif"
    a = flexjoint.animate(run, path)
    data = path.read_bytes()
    assert data[:6] == b"GIF89a"
    assert (a.path, a.frames, a.bytes, a.fps, a.speed) == (str(path), 13, len(data), 25.0, 1.0)
    assert a.seconds > 0.0
    # The GIF's own size: the runner's 640 x 480 frames.
    assert int.from_bytes(data[6:8], "little") == 640 and int.from_bytes(data[8:10], "little") == 480
    assert "13 frames" in repr(a)
    # The same as the method on the run.
    b = run.animate(tmp_path / "again.gif")
    assert b.frames == a.frames


def test_slow_motion_has_more_frames_and_bad_options_are_refused(run, tmp_path):
    slow = flexjoint.animate(run, tmp_path / "slow.gif", speed=0.25)
    assert slow.frames == 50
    with pytest.raises(ValueError, match="animation speed = 0"):
        flexjoint.animate(run, tmp_path / "bad.gif", speed=0.0)
    with pytest.raises(ValueError, match="animation fps = 100"):
        flexjoint.animate(run, tmp_path / "bad.gif", fps=100)
    with pytest.raises(TypeError, match="flexjoint.Run"):
        flexjoint.animate({"p[1]": []}, tmp_path / "bad.gif")


def test_a_notebook_shows_it_inline(run, tmp_path):
    a = flexjoint.animate(run, tmp_path / "arm.gif")
    page = a._repr_html_()
    m = re.fullmatch(r'<img src="data:image/gif;base64,([A-Za-z0-9+/=]+)" alt="[^"]*"/>', page)
    assert m, page[:200]
    assert base64.b64decode(m.group(1)) == (tmp_path / "arm.gif").read_bytes()
    # Where IPython is installed, its HTML formatter (what Jupyter calls) takes the object.
    try:
        from IPython.core.formatters import HTMLFormatter
    except ImportError:
        return
    assert HTMLFormatter()(a) == page


def test_a_wall_scenario_keeps_its_wall(tmp_path):
    run = flexjoint.run({"backend": "reference", "duration": 0.3, "push": [], "wall": {"p": [0.25, 0.0]}})
    assert run.scene["wall"]["p"] == [0.25, 0.0]
    assert run.scene["l"] == [0.343, 0.267]
    assert flexjoint.animate(run, tmp_path / "wall.gif", fps=10).frames == 3
