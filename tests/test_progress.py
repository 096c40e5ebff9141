"""Progress reporter: farm lines off a terminal, an in-place bar on one, silence when quiet."""

import io
import re
from datetime import datetime, timedelta

import pytest

from mocapclean.cli.progress import Progress


class _Clock:
    """Fake monotonic clock and wall clock advancing by a given step per reading."""

    def __init__(self, step=3.2):
        self.t, self.step = 0.0, step

    def __call__(self):
        value = self.t
        self.t += self.step
        return value

    def now(self):
        return datetime(2026, 12, 13, 10, 0, 0) + timedelta(seconds=self.t)


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _progress(stream, **kwargs):
    clock = _Clock()
    return Progress(480, stream=stream, clock=clock, now=clock.now, **kwargs)


def test_non_tty_writes_timestamped_lines_and_parseable_percentages():
    stream = io.StringIO()
    with _progress(stream) as progress:
        progress.log("read /World/cow 480 frames")
        progress.advance(96, "window 1/5 frames 0-95")
        progress.advance(96, "window 2/5 frames 96-191")
    lines = stream.getvalue().splitlines()
    assert lines[0] == "2026-12-13T10:00:03 read /World/cow 480 frames"
    assert lines[1] == "2026-12-13T10:00:06 window 1/5 frames 0-95 3.2s ETA 13s"
    assert lines[2:4] == ["Progress: 20%", "openjd_progress: 20"]
    assert lines[4] == "2026-12-13T10:00:09 window 2/5 frames 96-191 3.2s ETA 10s"
    assert lines[5:7] == ["Progress: 40%", "openjd_progress: 40"]
    assert "\r" not in stream.getvalue()
    # The form a farm manager's regular expression looks for.
    assert [int(m) for m in re.findall(r"^Progress: (\d+)%$", stream.getvalue(), re.M)] == [20, 40]
    assert [int(m) for m in re.findall(r"^openjd_progress: (\d+)$", stream.getvalue(), re.M)] == [20, 40]


def test_percent_rounds_down_and_reaches_100_only_at_the_end():
    stream = io.StringIO()
    progress = Progress(3, stream=stream, tty=False)
    progress.advance(2, "a")
    assert progress.percent == 66
    progress.advance(1, "b")
    assert progress.percent == 100
    assert Progress(0, stream=stream).percent == 100


def test_explicit_duration_for_parallel_work():
    stream = io.StringIO()
    _progress(stream).advance(10, "window 3/5 frames 192-287", seconds=12.34)
    # The ETA comes from the wall clock since the start (3.2 s for 10 of 480 frames), not the work's own seconds.
    assert stream.getvalue().splitlines()[0].endswith("window 3/5 frames 192-287 12.3s ETA 150s")


def test_tty_redraws_one_line_in_place():
    stream = _Terminal()
    with _progress(stream, width=10) as progress:
        progress.advance(240, "window 1/2 frames 0-239 long message")
        progress.advance(240, "window 2/2")
    text = stream.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")
    first, second = text.rstrip("\n").split("\r")[1:]
    assert first == "[#####-----]  50% window 1/2 frames 0-239 long message 3.2s ETA 3s"
    assert second.startswith("[##########] 100% window 2/2 3.2s") and len(second) == len(first)
    assert "ETA" not in second
    assert "Progress:" not in text


def test_tty_log_prints_above_the_bar_and_redraws_it():
    stream = _Terminal()
    progress = _progress(stream, width=4)
    progress.advance(120, "w1")
    progress.log("warning: frame 1003 did not converge")
    text = stream.getvalue()
    assert "\rwarning: frame 1003 did not converge\n" in text
    assert text.endswith("\r[#---]  25% w1 3.2s ETA 10s")


def test_quiet_writes_nothing_but_keeps_count():
    for stream in (io.StringIO(), _Terminal()):
        with _progress(stream, quiet=True) as progress:
            progress.log("x")
            progress.advance(480, "all")
        assert stream.getvalue() == "" and progress.percent == 100


def test_invalid_amounts_are_rejected():
    with pytest.raises(ValueError):
        Progress(-1, stream=io.StringIO())
    with pytest.raises(ValueError):
        Progress(10, stream=io.StringIO()).advance(-1, "x")
