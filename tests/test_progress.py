"""Progress with ETA (twin.progress): a tqdm bar on a terminal, plain lines elsewhere."""

from __future__ import annotations

import io

from twin.progress import Progress, eta


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_eta_known_values():
    # mean 5 s per item over 2 items, 4 left: 20 s
    assert eta(10.0, 2, 6) == "0:20"
    # 3600 s for 1 of 3: 7200 s left
    assert eta(3600.0, 1, 3) == "2:00:00"
    assert eta(90.0, 3, 4) == "0:30"
    assert eta(0.0, 0, 5) == "?" and eta(5.0, 0, 5) == "?"
    assert eta(5.0, 5, 5) == "0:00"


def test_plain_lines_off_a_terminal():
    out = io.StringIO()
    bar = Progress(200, "scn", stream=out, min_s=0.0, every_s=0.0)
    for k in (50, 100, 200):
        bar.update(k)
    bar.close()
    text = out.getvalue()
    assert "\r" not in text                         # no carriage returns in a CI log
    lines = text.splitlines()
    assert lines[0].startswith("scn: 50/200 frames (25 %), ") and " ETA " in lines[0]
    assert lines[1].startswith("scn: 100/200 frames (50 %)")
    assert lines[-1].startswith("scn: 200/200 frames in ") and len(lines) == 4


def test_plain_lines_are_spaced_in_time():
    out = io.StringIO()
    bar = Progress(1000, "scn", stream=out, min_s=0.0, every_s=3600.0)
    for k in range(1, 1001):
        bar.update(k)
    bar.close()
    assert len(out.getvalue().splitlines()) == 2    # the first, and the end


def test_a_tqdm_bar_on_a_terminal():
    out = Terminal()
    bar = Progress(100, "scn", stream=out, min_s=0.0, unit="runs")
    for k in range(1, 101):
        bar.update(k)
    bar.close()
    text = out.getvalue()
    assert "\r" in text and "ETA" in text and "100/100" in text and "runs" in text


def test_quiet_and_short_jobs_say_nothing():
    for kw in ({"quiet": True, "min_s": 0.0}, {"min_s": 3600.0}):
        for stream in (io.StringIO(), Terminal()):
            bar = Progress(10, "scn", stream=stream, every_s=0.0, **kw)
            for k in range(1, 11):
                bar.update(k)
            bar.close()
            assert stream.getvalue() == ""
