"""Foxglove: the live view over the Foxglove SDK's WebSocket server (a `Recorder`) and streaming a
flight log to it. The only module that imports foxglove.

The server binds `viz.foxglove.host:port` (127.0.0.1:8765 unless configured) and advertises the
log's own topics with the log's schemas (groundstation/record/live_topics.py), so a layout made for a log works
live. Only what a client subscribed to is encoded.

Threads: `put`/`event` only enqueue; a worker thread encodes and publishes. Live (`gs fly`) the
queue is bounded and a full queue drops records (counted in `dropped`): the 20 Hz loop never
waits. The SDK queues each client's messages (`viz.foxglove.backlog`) and drops the oldest when a
client does not read, so a stalled client cannot block the worker either; stopping the server
waits at most `STOP_WAIT_S` for its clients (the listening socket closes at once).

Paced (`gs sim` in virtual time, `gs replay --foxglove`): the run is streamed at
`viz.foxglove.speed` x its own pace, from the first client subscription on
(`viz.foxglove.wait_for_client`), and served until the stream ends or Ctrl-C.
"""

from __future__ import annotations

import atexit
import logging
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator, Sequence

from groundstation.core.errors import GsError
from groundstation.record.live_topics import LiveEncoder, live_channels, log_messages
from groundstation.record.trace import Event, TickRecord

log = logging.getLogger(__name__)

STOP_WAIT_S = 2.0  # at most this long for the SDK to close its clients (a stalled one included)
_STOP = object()
_BATCH_MAX = 20  # records encoded together at most (when the worker is behind)
_BATCH_WAIT_S = 0.2  # at most this long for the next tick of a batch (a slow loop: publish what there is)


class FoxgloveError(GsError):
    """The Foxglove server cannot be started (the address is taken, the host unknown)."""


class _Listener:
    """Server callbacks (SDK threads): counts subscriptions, wakes whoever waits for the first."""

    def __init__(self):
        self.subscribed = threading.Event()
        self.subscriptions = 0
        self.clients: set[int] = set()

    def on_subscribe(self, client, channel) -> None:
        self.subscriptions += 1
        self.clients.add(client.id)
        self.subscribed.set()

    def on_unsubscribe(self, client, channel) -> None:
        pass


class FoxgloveServer:
    """A Foxglove WebSocket server with one channel per topic, in its own SDK context.
    `channels`: (topic, schema name, schema encoding, schema data, message encoding)."""

    def __init__(self, channels: Iterable[tuple[str, str, str, bytes, str]], host: str, port: int, backlog: int):
        import foxglove

        self._ctx = foxglove.Context()
        self.listener = _Listener()
        self.channels = {}
        for topic, name, enc, data, msg_enc in channels:
            schema = foxglove.Schema(name=name, encoding=enc, data=data) if name else None
            self.channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding=msg_enc, context=self._ctx)
        try:
            self._server = foxglove.start_server(
                name="gs",
                host=host,
                port=port,
                context=self._ctx,
                server_listener=self.listener,
                message_backlog_size=backlog,
            )
        except RuntimeError as exc:
            raise FoxgloveError(
                f"viz.foxglove: cannot serve on {host}:{port}: {str(exc).removeprefix('FoxgloveError: ')}"
                " (another gs or Foxglove bridge on that port? set viz.foxglove.port, 0 picks a free one)"
            ) from None
        self.host, self.port = host, self._server.port
        self._stopped = False
        atexit.register(self.stop)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def subscribed(self) -> set[str]:
        """The topics some client is subscribed to now."""
        return {t for t, c in self.channels.items() if c.has_sinks()}

    def publish(self, messages: Iterable[tuple[str, int, bytes]]) -> int:
        n = 0
        for topic, log_ns, data in messages:
            self.channels[topic].log(data, log_time=log_ns)
            n += 1
        return n

    def stop(self) -> None:
        """Stop serving: the socket closes at once; the SDK's goodbye to its clients is waited for
        at most STOP_WAIT_S (a client that stopped reading would hold it much longer)."""
        if self._stopped:
            return
        self._stopped = True
        atexit.unregister(self.stop)
        t = threading.Thread(target=self._server.stop, name="foxglove-stop", daemon=True)
        t.start()
        t.join(STOP_WAIT_S)
        for ch in self.channels.values():
            ch.close()


class _Pacer:
    """Waits until an item of time `t` is due: `speed` x real time from the first item (speed 0:
    no waiting). `stop` ends every wait."""

    def __init__(self, speed: float, stop: threading.Event):
        self.speed, self.stop = speed, stop
        self._t0: tuple[float, float] | None = None

    def wait(self, t: float) -> bool:
        """False if stopped while waiting."""
        if self._t0 is None:
            self._t0 = (time.monotonic(), t)
        if self.speed > 0:
            due = self._t0[0] + (t - self._t0[1]) / self.speed
            delay = due - time.monotonic()
            if delay > 0 and self.stop.wait(delay):
                return False
        return not self.stop.is_set()


class FoxgloveLiveView:
    """A `Recorder` publishing the run to Foxglove (see the module docstring). `speed` None: live
    (records are published as they come; gs fly); a number: paced (gs sim, see `serve_to_end`)."""

    def __init__(
        self,
        names: Sequence[str],
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        rate_hz: float = 20.0,
        queue_max: int = 100,
        backlog: int = 256,
        batch_ticks: int = 1,
        speed: float | None = None,
        wait_for_client: bool = True,
        clock=None,
    ):
        self.names = tuple(names)
        self.encoder = LiveEncoder(self.names, rate_hz)
        self.server = FoxgloveServer([(*c, "protobuf") for c in live_channels(self.names)], host, port, backlog)
        self.url = self.server.url
        self.paced = speed is not None
        self._batch_ticks = max(1, batch_ticks)
        self._clock = clock
        self.dropped = 0
        self.published = 0
        self.records = 0
        self._closed = False
        self._stop = threading.Event()
        self._done = threading.Event()  # the paced stream has been sent to its end
        self._wait_for_client = wait_for_client and self.paced
        if self.paced:
            self._items: deque = deque()
            self._more = threading.Condition()
            self._input_done = False
            self._pacer = _Pacer(speed, self._stop)
            target = self._run_paced
        else:
            self._queue: queue.Queue = queue.Queue(maxsize=queue_max)
            target = self._run_live
        self._thread = threading.Thread(target=target, name="foxglove-live", daemon=True)
        self._thread.start()

    # Recorder protocol (the tick's thread: enqueue only)
    def put(self, record: TickRecord) -> None:
        self._offer(("tick", record, self._now(record.t_s + record.lateness_s)))

    def event(self, event: Event) -> None:
        self._offer(("event", event, self._now(event.t_s)))

    def close(self) -> None:
        """No more records. Live: the worker ends and the server stops. Paced: the server keeps
        streaming until `serve_to_end` (or the process) ends."""
        if self._closed:
            return
        self._closed = True
        if self.paced:
            with self._more:
                self._input_done = True
                self._more.notify_all()
            return
        self._queue.put(_STOP)
        self._thread.join(timeout=5)
        self.stop()

    def stop(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self.paced:
            with self._more:
                self._more.notify_all()
        self.server.stop()
        if self.dropped:
            log.warning("Foxglove live view: %d records dropped (the view fell behind)", self.dropped)

    def serve_to_end(self, stream=sys.stderr) -> bool:
        """Paced: block until the stream has been sent or Ctrl-C, then stop. True if it was sent."""
        if not self.paced:
            return True
        try:
            if stream is not None and not self._done.is_set():
                when = "once a client subscribes" if self._wait_for_client else "now"
                print(
                    f"gs: streaming the run to Foxglove on {self.url} at {self._pacer.speed:g}x {when}; Ctrl-C to stop",
                    file=stream,
                    flush=True,
                )
            while not self._done.wait(0.2):
                pass
            return True
        except KeyboardInterrupt:
            return False
        finally:
            self.stop()

    # -- internals
    def _now(self, fallback_t_s: float) -> float:
        return self._clock.now() if self._clock is not None else fallback_t_s

    def _offer(self, item) -> None:
        if self._closed:
            return
        self.records += 1
        if self.paced:
            with self._more:
                self._items.append(item)
                self._more.notify()
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1  # a live view may skip frames; the log has them all

    def _publish(self, items: list) -> None:
        """Encode and publish consecutive items (ticks batched, events in their place)."""
        want = self.server.subscribed()
        ticks: list = []

        def flush_ticks():
            if ticks:
                recs, t_rec = [r for r, _ in ticks], [t for _, t in ticks]
                self.published += self.server.publish(self.encoder.ticks(recs, t_rec, want))
                ticks.clear()

        for kind, obj, t_rec in items:
            if kind == "tick":
                ticks.append((obj, t_rec))
            else:
                flush_ticks()
                self.published += self.server.publish(self.encoder.event(obj, t_rec, want))
        flush_ticks()

    def _flush_block(self) -> None:
        """The last, open /gs/tick block (at the end of the run)."""
        self.published += self.server.publish(self.encoder.flush_block(self.server.subscribed()))

    def _run_live(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                self._flush_block()
                return
            # Encoding costs mostly per call, not per tick: wait for `batch_ticks` ticks (one
            # period each) and encode them together; take whatever else is queued (behind: up to
            # _BATCH_MAX). The first tick of a batch arrives (batch_ticks - 1) periods later.
            batch = [item]
            ticks = item[0] == "tick"
            stop = False
            while len(batch) < _BATCH_MAX:
                try:
                    wait = ticks < self._batch_ticks
                    nxt = self._queue.get(timeout=_BATCH_WAIT_S) if wait else self._queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is _STOP:
                    stop = True
                    break
                batch.append(nxt)
                ticks += nxt[0] == "tick"
            try:
                self._publish(batch)
                if stop:
                    self._flush_block()
                    return
            except Exception:  # noqa: BLE001 - a broken view must not take the run down
                log.exception("Foxglove live view: cannot publish; the view stops updating")
                return

    def _next_paced(self):
        with self._more:
            while not self._items and not self._input_done and not self._stop.is_set():
                self._more.wait()
            return self._items.popleft() if self._items and not self._stop.is_set() else None

    def _run_paced(self) -> None:
        if self._wait_for_client:
            while not self.server.listener.subscribed.wait(0.2):
                if self._stop.is_set():
                    return
            time.sleep(0.2)  # a client subscribes to its topics one message after another
        first = True
        while True:
            item = self._next_paced()
            if item is None:
                if not self._stop.is_set():
                    self._flush_block()
                break
            kind, obj, _ = item
            if not self._pacer.wait(obj.t_s):
                return
            if first:  # message times: now, as a live flight's would be
                self.encoder.offset_ns = time.time_ns() - int(round(obj.t_s * 1e9))
                first = False
            try:
                self._publish([(kind, obj, obj.t_s)])
            except Exception:  # noqa: BLE001
                log.exception("Foxglove view: cannot publish; the stream stops")
                break
        self._done.set()


def open_foxglove_view(names, cfg, *, realtime: bool, clock=None, quiet: bool = False) -> FoxgloveLiveView:
    """`--viz foxglove`: live in real time (gs fly), paced in virtual time (gs sim)."""
    fc = cfg.viz.foxglove
    view = FoxgloveLiveView(
        names,
        host=fc.host,
        port=fc.port,
        rate_hz=fc.rate_hz,
        queue_max=fc.queue_max_records,
        backlog=fc.backlog,
        batch_ticks=fc.batch_ticks,
        speed=None if realtime else fc.speed,
        wait_for_client=fc.wait_for_client,
        clock=clock,
    )
    if not quiet:
        print(f"gs: Foxglove live view on {view.url} (Foxglove: Open connection, Foxglove WebSocket)", flush=True)
    return view


def stream_log(
    path, *, host: str, port: int, speed: float, backlog: int, wait_for_client: bool = True, stream=sys.stderr
) -> int:
    """`gs replay LOG --foxglove`: serve the log's topics and stream its messages at `speed` x
    their recorded pace (from the first subscription when `wait_for_client`), until the end or
    Ctrl-C. Returns the number of messages sent."""
    channels, messages = log_messages(path)
    server = FoxgloveServer(channels, host, port, backlog)
    stop = threading.Event()
    sent = 0
    try:
        if stream is not None:
            when = "once a client subscribes" if wait_for_client else "now"
            print(f"gs: streaming {path} to Foxglove on {server.url} at {speed:g}x {when}; Ctrl-C to stop", file=stream)
            stream.flush()
        if wait_for_client:
            while not server.listener.subscribed.wait(0.2):
                pass
            time.sleep(0.2)
        sent = _stream(server, messages, _Pacer(speed, stop))
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        server.stop()
    return sent


def _stream(server: FoxgloveServer, messages: Iterator[tuple[str, int, bytes]], pacer: _Pacer) -> int:
    sent = 0
    for topic, log_ns, data in messages:
        if not pacer.wait(log_ns * 1e-9):
            break
        server.channels[topic].log(data, log_time=log_ns)
        sent += 1
    return sent
