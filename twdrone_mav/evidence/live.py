"""The live view: a run's log topics served over the Foxglove WebSocket protocol while it flies.

`twdrone sim/run --live HOST:PORT` starts Foxglove's own server (the foxglove-sdk package, extra
`live`) and publishes, as JSON with the same schemas and topics as the MCAP log (schema.py):

    /scene/obstacles  foxglove.SceneUpdate     at the start, every SCENE_PERIOD_S and whenever a
                                               client subscribes to it (late joiners get them)
    /tf               foxglove.FrameTransform  world -> base_link, every cycle
    /vehicle/pose     foxglove.PoseInFrame     the state the planner saw
    /reference/pose   foxglove.PoseInFrame     the reference xi_d
    /planner/path     foxglove.PosesInFrame    the optimal trajectory
    /twdrone/cycle    twdrone.Cycle            the cycle record itself, less its planned path
    /sensing/points   foxglove.PointCloud      the returns that hit since the last record sent
    /sensing/map      foxglove.PointCloud      the map's occupied cells, every SCENE_PERIOD_S

The control thread only appends the record to a bounded deque (`publish`: O(1), never blocks;
a full deque drops its oldest record). A publisher thread sends at most RATE_HZ records a second,
each time the newest one queued (the others are skipped and counted: the log has every cycle, a
view wants the latest), does no work while no client is connected, and gives the interpreter
back between messages. Building and encoding one cycle's messages took about 0.7 ms of Python
with the whole record and path; the record's 101 planned positions (half of it) are left out of
/twdrone/cycle and the path is drawn from every PATH_STRIDE-th of them (a picture: the log keeps
the exact path), and 25 Hz instead of the loop's 50 halves the rest. The server keeps a bounded backlog per client and drops a slow client's
oldest messages, so no client can hold the publisher up either.

With [sensing] enabled the publisher also feeds every record it takes, the skipped ones too,
to a mirror of the map (foxglove_sensing.py says why a mirror: the control thread never hands
its map over or waits on it), whether or not a client is connected, so a late joiner sees the
whole map; about 0.75 ms per ring frame, off the control thread. Records the full queue
dropped are missing from the mirror.
"""
from __future__ import annotations

import collections
import re
import threading
import time

import numpy as np

from . import foxglove as fg, foxglove_sensing
from ..errors import TwdroneError
from ..model.obstacles import inflation
from .encoding import encode_json, t_ns
from .record import CYCLE_TOPIC
from .schema import CYCLE_SCHEMA, CYCLE_SCHEMA_NAME, FOXGLOVE_TOPICS, MAP_TOPIC, POINTS_TOPIC, SCENE_TOPIC

SCENE_PERIOD_S = 1.0
RATE_HZ = 25.0            # records sent per second at most
PATH_STRIDE = 4           # every 4th point of the planned path (4 cm apart at 0.5 m/s), and the last
POLL_INTERVAL_S = 0.005
QUEUE_SIZE = 64           # records; about 1.3 s at 50 Hz
_TOPICS = {**FOXGLOVE_TOPICS, CYCLE_TOPIC: CYCLE_SCHEMA_NAME}


class LiveError(TwdroneError):
    """The live view cannot start (foxglove-sdk missing, a bad HOST:PORT, the port in use)."""


def parse_live(text: str) -> tuple[str, int]:
    """'HOST:PORT' (PORT 0 = any free port; ':PORT' = 127.0.0.1) -> (host, port)."""
    m = re.fullmatch(r"\[?([A-Za-z0-9_.:\-]*?)\]?:(\d{1,5})", text.strip())
    if not m or int(m.group(2)) > 65535:
        raise LiveError(f"--live expects HOST:PORT, e.g. 127.0.0.1:8765 or 0.0.0.0:8765 (got {text!r})")
    return m.group(1) or "127.0.0.1", int(m.group(2))


def cycle_messages(rec: dict, t: int):
    """(topic, message) pairs of one cycle record: the log's Foxglove topics, and the record
    without its planned path (sent on /planner/path; the log keeps it in the record)."""
    yield CYCLE_TOPIC, {k: v for k, v in rec.items() if k != "plan"}
    yield from fg.from_cycle(rec, t, PATH_STRIDE)


class LiveView:
    """A Foxglove WebSocket server fed from the control loop; `publish(record)` never blocks."""

    def __init__(self, address: str, cfg, queue_size: int = QUEUE_SIZE):
        self.host, self.port = parse_live(address)
        self._obstacles = cfg.scenario.obstacles
        self._inflation = inflation(cfg.vehicle.d, cfg.vehicle.l)
        self._sensing = foxglove_sensing.SensingTopics(cfg.to_dict(), SCENE_PERIOD_S) \
            if cfg.sensing.enabled else None
        self._seen = []   # the points of the records taken since the last one sent
        self._queue: collections.deque = collections.deque(maxlen=queue_size)
        self._stop = threading.Event()
        self._scene_wanted = threading.Event()
        self._thread = None
        self._server = None
        self._context = None
        self._channels = {}
        self.offered = self.published = self.skipped = self.subscriptions = 0
        self.error = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def start(self) -> "LiveView":
        try:
            import foxglove
            from foxglove.websocket import ServerListener
        except ImportError:
            raise LiveError("--live needs the foxglove-sdk package: pip install 'twdrone-mav[live]'") from None
        view = self

        class Listener(ServerListener):  # called on the server's own thread
            def on_subscribe(self, client, channel):
                view.subscriptions += 1
                if channel.topic == SCENE_TOPIC:
                    view._scene_wanted.set()

        context = self._context = foxglove.Context()  # the channels and the server live in it
        try:
            self._server = foxglove.start_server(name="twdrone-mav", host=self.host, port=self.port,
                                                 context=context, server_listener=Listener())
        except Exception as exc:  # noqa: BLE001 - the SDK's error types are its own (RuntimeError)
            raise LiveError(f"cannot serve the live view on {self.host}:{self.port}: {exc}") from None
        self.port = self._server.port
        for topic, name in _TOPICS.items():
            data = encode_json(CYCLE_SCHEMA) if name == CYCLE_SCHEMA_NAME else fg.schema_bytes(name)
            schema = foxglove.Schema(name=name, encoding="jsonschema", data=data)
            self._channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding="json",
                                                     context=context)
        self._thread = threading.Thread(target=self._run, name="twdrone-live", daemon=True)
        self._thread.start()
        return self

    def publish(self, record: dict) -> None:
        """Queue one cycle record (the control thread; O(1), never blocks, oldest dropped)."""
        self.offered += 1
        self._queue.append(record)

    def stats(self) -> dict:
        """Records offered by the loop, published (sent to the connected clients, if any),
        skipped (a newer one was queued: the rate limit), dropped (the queue was full);
        subscriptions the clients made."""
        return {"url": self.url, "offered": self.offered, "published": self.published,
                "skipped": self.skipped,
                "dropped": self.offered - self.published - self.skipped - len(self._queue),
                "subscriptions": self.subscriptions, "error": self.error}

    def close(self) -> dict:
        """Send the newest queued record (waiting up to a second), stop the thread and the
        server; returns the stats."""
        deadline = time.monotonic() + 1.0
        while self._queue and self._thread is not None and self._thread.is_alive() \
                and time.monotonic() < deadline:
            time.sleep(POLL_INTERVAL_S)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._server is not None:
            self._server.stop()
            self._server = None
        return self.stats()

    def _watched(self) -> bool:
        return any(ch.has_sinks() for ch in self._channels.values())

    def _newest(self):
        """The newest queued record (None if none); the older ones are skipped."""
        record = None
        while self._queue:
            if record is not None:
                self.skipped += 1
            record = self._queue.popleft()
            if self._sensing is not None:   # every record's frames, for the map and the points
                points = self._sensing.take(record)
                if points is not None:
                    self._seen.append(points)
                time.sleep(0)
        return record

    def sensing_messages(self, t: int):
        """(topic, message) pairs: the points seen since the last call, the map when due."""
        if self._sensing is None:
            return
        seen, self._seen = self._seen, []
        if seen:
            yield POINTS_TOPIC, foxglove_sensing.point_cloud(np.concatenate(seen), t)
        channel = self._channels.get(MAP_TOPIC)
        if channel is not None and channel.has_sinks() and self._sensing.map_due(t):
            yield MAP_TOPIC, foxglove_sensing.map_cloud(self._sensing.map, t)

    def _run(self):
        next_scene = next_record = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if self._obstacles and (now >= next_scene or self._scene_wanted.is_set()):
                    self._scene_wanted.clear()
                    self._send(SCENE_TOPIC, fg.scene_update(self._obstacles, t_ns(time.time()),
                                                            self._inflation), t_ns(time.time()))
                    next_scene = now + SCENE_PERIOD_S
                record = self._newest() if now >= next_record else None
                if record is None:
                    time.sleep(POLL_INTERVAL_S)
                    continue
                next_record = now + 1.0 / RATE_HZ
                if self._watched():
                    t_wall = record.get("t_wall")
                    t = t_ns(t_wall if isinstance(t_wall, (int, float)) else time.time())
                    for topic, msg in [*cycle_messages(record, t), *self.sensing_messages(t)]:
                        self._send(topic, msg, t)
                        time.sleep(0)  # give the interpreter back between messages
                else:
                    self._seen = []   # nobody saw them
                self.published += 1
        except Exception as exc:  # noqa: BLE001 - the run goes on without its live view
            self.error = f"{type(exc).__name__}: {exc}"

    def _send(self, topic, msg, t):
        channel = self._channels[topic]
        if channel.has_sinks():
            channel.log(encode_json(msg), log_time=t)
