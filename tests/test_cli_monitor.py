"""``canmon monitor`` on the terminal: its state lines, the counts it prints, the bus it finds."""

from __future__ import annotations

import pytest

from canmon.bus.codec import Codec
from canmon.classifier import Classifier
from canmon.cli.monitor import state_line
from canmon.monitor import Monitor
from canmon.monitor.intake import Counters
from canmon.monitor.status import status_counts
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import parse_scenario


@pytest.fixture(scope="module")
def classifier() -> Classifier:
    with Classifier.load() as c:
        yield c


def test_state_line_has_no_time_before_the_first_frame_then_the_frame_time(classifier: Classifier) -> None:
    monitor = Monitor(classifier)
    first = state_line(monitor)
    assert "inf" not in first and not first.startswith("t=")  # was 't=-inf PLA=not_available ...'
    assert first.split()[0] == "PLA=not_available" and len(first.split()) == 9
    frames = Emulator(parse_scenario({"seed": 3}), start_time=1000.0).step(100)
    monitor.feed(frames)
    assert state_line(monitor).startswith(f"t={monitor.clock:.2f} PLA=")
    assert 1000.0 <= monitor.clock < 1001.0


def test_status_counts_are_the_true_counts_and_say_where_the_bus_held_them() -> None:
    c = Counters(frames=70_000, crc_errors=2, dlc_errors=1, counter_errors=4, duplicates=1, timeouts=3336)
    line = status_counts(Codec(), c)
    # the terminal gives 3,336 (the bus got 255, the signal's maximum; FramesReceived rolls over)
    assert line == ("frames received 70000, rejected (crc, dlc, range) 3, counter errors 5, "
                    "timeouts 3336 (MonitorStatus: 255, its maximum)")
    assert "maximum" not in status_counts(Codec(), Counters(timeouts=255))
