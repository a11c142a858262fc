"""The vehicle's range frames on the companion's link (link/ranges.py, issue 32)."""
from __future__ import annotations

from helpers.fake_transport import FakeTransport, message
from helpers.mavlink_peers import Sitl
from helpers.polling import wait_until
from twdrone_mav.link.connection import Link
from twdrone_mav.link.ranges import RANGE_INBOX, RangeSensors
from twdrone_mav.settings import load_config
from twdrone_mav.sitl.mav2 import mavlink


_FIELDS = dict(time_usec=5, distances=[100] * 72, increment=5, increment_f=0.0, angle_offset=0.0,
               min_distance=20, max_distance=1200, frame=mavlink.MAV_FRAME_BODY_FRD)


def _msg(**kw):
    return message(_FIELDS, **kw)


def test_frames_are_kept_in_order_bounded_and_bad_ones_counted():
    t = FakeTransport()
    ranges = RangeSensors(t)
    on = t.handlers["OBSTACLE_DISTANCE"]
    on(_msg(), 1.0)
    on(_msg(increment=0, increment_f=0.0), 1.1)                  # no angle step: not a ring
    on(_msg(frame=mavlink.MAV_FRAME_GLOBAL_INT), 1.2)           # not body FRD or local NED
    on(_msg(min_distance=500, max_distance=100), 1.3)
    on(_msg(frame=mavlink.MAV_FRAME_GLOBAL, increment_f=2.5), 1.4)   # 0: an old sender's body FRD
    got = ranges.take()
    assert [f.t_received for f in got] == [1.0, 1.4] and ranges.take() == []
    assert got[1].frame == mavlink.MAV_FRAME_BODY_FRD and got[1].increment_deg == 2.5
    assert got[0].increment_deg == 5.0 and got[0].distances[0] == 100
    assert t.counts["range_frames_invalid"] == 3 and t.counts["range_frames"] == 2
    for k in range(RANGE_INBOX + 5):
        on(_msg(time_usec=k), 2.0 + k)
    got = ranges.take()
    assert len(got) == RANGE_INBOX and got[-1].time_usec == RANGE_INBOX + 4
    assert t.counts["range_frames_dropped"] == 5


def test_the_sitls_ring_reaches_the_link():
    cfg = load_config(None, ["sitl.range_ring.enabled=true", "scenario.obstacles=[]",
                             'sitl.world=[{type="box", center=[2.0, 0.0, 0.5], size=[0.2, 4.0, 3.0]}]'])
    sitl = Sitl(cfg, ("udpin:127.0.0.1:0",))
    link = Link(load_config(None, [f'link.connection="udpout:127.0.0.1:{sitl.port()}"']).link, cfg.vehicle)
    try:
        link.open()
        frames = []
        assert wait_until(lambda: frames.extend(link.take_range_frames()) or len(frames) >= 3, 10.0)
        f = frames[-1]
        assert f.distances[0] == 190 and f.distances[36] == f.max_cm + 1 and f.increment_deg == 5.0
        assert frames[-1].time_usec > frames[0].time_usec
    finally:
        link.close()
        sitl.stop()
