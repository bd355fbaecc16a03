"""The serial link drops during a collection and comes back: the host reconnects and continues the same
recording; no row is repeated, none is lost beyond the gap, and the gap is in the event log."""

from __future__ import annotations

import time

import numpy as np

from host.data.collect import collect
from host.data.recording import open_recording
from host.board.serial_plant import SerialPlant
from host.firmware.sitl import Sitl
from host.data.surface import TensionBand


class UnpluggedOnce(SerialPlant):
    """Its port is closed under it once, a few chunks into the recording, and stays away for 0.3 s."""

    calls = 0

    def take_events(self):
        UnpluggedOnce.calls += 1
        if UnpluggedOnce.calls == 5:
            self.link.port.close()
            time.sleep(0.3)
        return super().take_events()


def test_collection_survives_a_dropped_link(program, tmp_path):
    def factory(seed, run):
        sitl = Sitl(program, rate_hz=100, seed=seed)
        return UnpluggedOnce(sitl.port, home_mm=sitl.robot.home_cables(), sitl=sitl, reconnect_s=20)

    collect(tmp_path / "rec", factory, seconds=30.0, band=TensionBand(5.0, 40.0), progress=False)
    rec = open_recording(tmp_path / "rec")
    t = rec.table().column("t").to_numpy()
    assert np.all(np.diff(t) > 0)  # nothing repeated, all in order
    jumps = np.flatnonzero(np.diff(t) > 1.5 / 100)
    assert len(jumps) == 1  # one gap; everything else tick after tick
    gaps = [e for e in rec.events if e.get("kind") == "link_gap"]
    assert len(gaps) == 1
    lost, resumed = gaps[0]["t_lost"], gaps[0]["t_resumed"]
    assert abs(t[jumps[0]] - lost) < 1e-6  # the last row before the gap, then the first tick after it
    assert abs(t[jumps[0] + 1] - (resumed + 0.01)) < 1e-6
    assert round((resumed - lost) * 100) >= 30  # the outage, in robot time (whole ticks: 0.3 s is 0.2999... apart)
    assert set(rec.table().column("run").to_numpy().tolist()) == {0}  # the same run goes on
    missing = int(round((t[jumps[0] + 1] - t[jumps[0]]) * 100)) - 1  # the ticks of the gap, no others
    assert len(t) == int(round((t[-1] - t[0]) * 100)) + 1 - missing
