"""Serve a replay's channels live to the Foxglove app through the Foxglove SDK's WebSocket server, without ROS.

The channels are those of :func:`proprioterrain.spot.channels.message_stream`, sent as they are in the MCAP: CDR
messages with ``ros2msg`` schemas. The Foxglove app decodes those natively (as from a ROS 2 bridge), and the
topics, types and message paths are then the same live as in the recorded MCAP, so one layout
(``foxglove/proprioterrain-layout.json``) serves both; JSON channels would need their own paths and schemas.

Messages go out at the recording's pace (``speed`` times real time; ``0`` as fast as possible), stamped with the
recording's time, which the server also broadcasts as its clock (the ``time`` capability) so the app's time
follows the recording. The stream starts once a client subscribes, so the app sees a session from its start.
"""

from __future__ import annotations

import math
import threading
import time as _time
from collections.abc import Callable, Iterable, Iterator

import foxglove
from foxglove.websocket import Capability, ChannelView, Client, ServerListener

from proprioterrain.errors import InputError, first_line
from proprioterrain.spot.channels import MessageStream

__all__ = ["DEFAULT_PORT", "SUBPROTOCOLS", "paced", "serve"]

DEFAULT_PORT = 8765
"""The Foxglove app's default for a Foxglove WebSocket connection."""
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
"""The Foxglove WebSocket protocol's names: foxglove-sdk 0.30 serves ``foxglove.sdk.v1`` (and ``.v1.1``), the
successor of ``foxglove.websocket.v1`` with the same advertise / subscribe / message-data exchange."""
SETTLE_S = 1.0
"""After a first subscription, how long to wait for the client's other subscriptions before streaming."""


class _Subscriptions(ServerListener):
    """The SDK's server listener: which channels some client subscribed to."""

    def __init__(self) -> None:
        self.channels: set[int] = set()
        self.first = threading.Event()
        self.changed = threading.Condition()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self.changed:
            self.channels.add(int(channel.id))
            self.first.set()
            self.changed.notify_all()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        """Channels stay counted: a client that leaves does not hold the stream back."""


def paced(
    messages: Iterable[tuple[int, int, bytes]],
    speed: float,
    *,
    clock: Callable[[], float] = _time.monotonic,
    sleep: Callable[[float], None] = _time.sleep,
) -> Iterator[tuple[int, int, bytes]]:
    """``messages`` (log time ns first), each held back until ``speed`` × real time has reached it since the
    first; ``speed`` 0: no waiting."""
    start = clock()
    t0: int | None = None
    for m in messages:
        t0 = m[0] if t0 is None else t0
        if speed > 0:
            wait = start + (m[0] - t0) / 1e9 / speed - clock()
            if wait > 0:
                sleep(wait)
        yield m


def serve(
    stream: MessageStream,
    *,
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    speed: float = 1.0,
    wait_for_client: float | None = None,
    linger: float = 1.0,
    say: Callable[[str], None] = print,
    clock: Callable[[], float] = _time.monotonic,
    sleep: Callable[[float], None] = _time.sleep,
) -> int:
    """Serve ``stream`` on ``ws://host:port`` (``port`` 0: a free one, said in the first line) and return the
    number of messages sent.

    Waits up to ``wait_for_client`` seconds (None: until one comes) for a client's subscription, streams at
    ``speed`` × the recorded rate, keeps the server up ``linger`` seconds for the last messages to leave, then
    stops it. Ctrl-C stops it early.
    """
    if not (speed >= 0 and math.isfinite(speed)):
        raise InputError(f"live view: speed must be a finite number ≥ 0 (0: as fast as possible), not {speed}")
    context = foxglove.Context()
    channels = [
        foxglove.Channel(
            c.topic,
            schema=foxglove.Schema(name=c.msgtype, encoding="ros2msg", data=c.msgdef.encode()),
            message_encoding="cdr",
            context=context,
        )
        for c in stream.channels
    ]
    ids = {ch.id() for ch in channels}
    listener = _Subscriptions()
    try:
        server = foxglove.start_server(
            name="proprioterrain",
            host=host,
            port=port,
            context=context,
            server_listener=listener,
            capabilities=[Capability.Time],
            supported_encodings=["cdr"],
            message_backlog_size=len(stream.messages) + 16 if speed == 0 else None,
        )
    except Exception as err:  # the SDK raises its own RuntimeError-like errors for a taken port or bad host
        raise InputError(f"live view: cannot serve on {host}:{port} ({first_line(err)})") from err
    sent = 0
    try:
        say(f"Foxglove live view on ws://{host}:{server.port} ({len(channels)} channels): open a Foxglove WebSocket")
        if not listener.first.wait(wait_for_client):
            say(f"no client subscribed within {wait_for_client:g} s: nothing sent")
            return 0
        with listener.changed:
            listener.changed.wait_for(lambda: ids <= listener.channels, timeout=SETTLE_S)
        last = -1
        for ns, k, data in paced(stream.messages, speed, clock=clock, sleep=sleep):
            if ns != last:
                server.broadcast_time(ns)
                last = ns
            channels[k].log(data, log_time=ns)
            sent += 1
        sleep(linger)
    except KeyboardInterrupt:
        say(f"stopped after {sent} messages")
    finally:
        server.stop()
    return sent
