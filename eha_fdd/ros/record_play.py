"""Live recording and playback of the interface contract's topics, for machines without ``ros2 bag``.

``record``: one rclpy node subscribes to the contract topics with ``raw=True`` (serialized CDR,
never deserialized) and writes every message as it arrives with the ``rosbags`` Writer (log time
= receive time, ns since the epoch; rosbag2 version 9, MCAP or SQLite3). It never overwrites, and
closes the bag (``metadata.yaml``) on ``--duration`` expiry, SIGINT and SIGTERM. Every
``flush_interval_s`` what it has written is made durable (``io.reindex.make_durable``: a SQLite3
commit in WAL mode, an MCAP chunk closed and fsynced), so a SIGKILL or a power cut loses at most
that much; ``eha-fdd reindex`` then rebuilds the bag from its storage file.

``play``: publishes a recording's serialized messages onto their topics at the recorded pace
(log times) times ``rate`` (0 = as fast as possible), as ``ros2 bag play`` does. ``/eha_fdd/jam``
is published latched (reliable, transient_local, depth 1), everything else reliable depth 100.

On stderr, ``record`` prints a line once it is subscribed (``recording ...``), one at the first
message (``receiving ...``) and a summary; ``play`` a summary. Bad input is one line
(``RecordingError``, the same messages as ``recordings.read_recording`` for a bad bag) and exit 2.
"""
from __future__ import annotations

import importlib
import math
import signal
import sys
import time
from pathlib import Path

from .. import contract
from ..io import reindex
from ..io.recordings import RecordingError, check_bag_dir, unreadable

# absolute topic -> type: every topic of the contract (inputs, optional inputs, outputs)
TOPICS: dict[str, str] = {t.path: t.msgtype for t in contract.ALL}
STORAGES = ("mcap", "sqlite3")
# play: how long to wait for every topic to have a matched subscriber before starting (what is
# published before discovery completes is lost to volatile subscribers)
DISCOVERY_WAIT_S = 5.0
DISCOVERY_SETTLE_S = 0.5
# play: how long to wait at the end for reliable subscribers to acknowledge the last messages
ACK_WAIT_S = 5.0
_POLL_S = 0.1
# record: at most this many messages taken from one topic per callback (keeps the stop flag live)
_DRAIN_MAX = 1000
# record: at the stop, at most this long to write what has already arrived
_FINAL_DRAIN_S = 1.0


class LiveError(RecordingError):
    """A bad argument to record/play; one line (caught with RecordingError by the CLI)."""


def _qos(topic: str):
    """The contract's QoS of a topic (the signal QoS for one it does not name)."""
    from .common import qos_profile
    t = contract.by_path().get(topic)
    return qos_profile(t.qos if t is not None else contract.SIGNAL_QOS)


def _bag_qos(topic: str) -> list:
    """offered_qos_profiles for metadata.yaml: the contract's latched QoS on the latched topics
    (jam, bench lock), so a ``ros2 bag play`` elsewhere also publishes them transient_local; the
    default for the rest.
    """
    t = contract.by_path().get(topic)
    if t is None or not t.qos.transient_local:
        return []
    from rosbags.rosbag2.metadata import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                          QosTime)
    zero = QosTime(0, 0)
    return [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
                QosLiveliness.AUTOMATIC, zero, False)]


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Name`` (rosidl_runtime_py if installed, else import)."""
    try:
        from rosidl_runtime_py.utilities import get_message
    except ImportError:
        get_message = None
    if get_message is not None:
        try:
            return get_message(msgtype)
        except (AttributeError, ModuleNotFoundError, ValueError):
            pass
    parts = msgtype.split("/")
    if len(parts) == 2:           # ROS 1 style pkg/Name
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise LiveError(f"message type '{msgtype}': not pkg/msg/Name")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError):
        raise LiveError(f"message type '{msgtype}': not installed (no Python module {parts[0]}.{parts[1]})") \
            from None


def _init_rclpy():
    """A private rclpy context without rclpy's own signal handlers (ours stop the loops)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    return context


def _shutdown(context, node=None, executor=None) -> None:
    if executor is not None:
        executor.shutdown(timeout_sec=1.0)
    if node is not None:
        node.destroy_node()
    if context.ok():
        context.shutdown()


def _select_topics(topics: list[str] | None) -> dict[str, str]:
    if not topics:   # all that can be made here (ros.common.available: JamStatus only where built)
        from .common import available
        return {t: mt for t, mt in TOPICS.items() if available(mt)}
    chosen = {}
    for t in topics:
        name = t if t.startswith("/") else "/" + t
        if name not in TOPICS:
            raise LiveError(f"topic '{t}': not a contract topic (one of {', '.join(TOPICS)})")
        chosen[name] = TOPICS[name]
    return chosen


class _RawTopic:
    """One raw subscription writing every message, stamped with its receive time, to the bag."""

    def __init__(self, node, topic: str, cls, writer, conn, counts: dict, on_first):
        self.topic, self.cls, self.writer, self.conn, self.counts = topic, cls, writer, conn, counts
        self.on_first = on_first
        self.sub = node.create_subscription(cls, topic, self.on_message, _qos(topic), raw=True)

    def write(self, raw: bytes, info: dict) -> None:
        # the middleware's reception time (rmw_fastrtps sets it); the wall clock if it does not
        self.writer.write(self.conn, info.get("received_timestamp") or time.time_ns(), raw)
        self.counts[self.topic] += 1

    def on_message(self, raw: bytes, info: dict) -> None:
        if self.on_first is not None and not any(self.counts.values()):
            self.on_first(self.topic)
        self.write(raw, info)
        # take what else is queued on this topic now: the executor's per-message cost (wait set,
        # task) would otherwise limit a Python recorder to a few thousand messages a second
        handle = self.sub.handle
        for _ in range(_DRAIN_MAX):
            with handle:
                taken = handle.take_message(self.cls, True)
            if taken is None:
                break
            self.write(*taken)


def record(out_dir: str | Path, duration_s: float | None = None, topics: list[str] | None = None,
           storage: str = "mcap", stream=None, flush_interval_s: float = 1.0) -> int:
    """Record the contract topics into the new rosbag2 directory ``out_dir``; see the module."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.errors import WriterError
    from rosbags.typesys import Stores, get_typestore

    stream = stream or sys.stderr
    out = Path(out_dir)
    if out.exists() or out.is_symlink():
        raise RecordingError(f"recording '{out}': already exists, not overwritten")
    if not out.parent.is_dir():   # as recordings.write_recording: a typo is not silently created
        raise RecordingError(f"recording '{out}': parent directory does not exist")
    if storage not in STORAGES:
        raise LiveError(f"recording '{out}': unknown storage '{storage}' (mcap or sqlite3)")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise LiveError(f"--duration {duration_s:g}: must be a positive number of seconds")
    if not (math.isfinite(flush_interval_s) and flush_interval_s > 0):
        raise LiveError(f"--flush-interval {flush_interval_s:g}: must be a positive number of seconds")
    selected = _select_topics(topics)
    classes = {t: message_class(mt) for t, mt in selected.items()}   # fail before creating anything
    from .common import with_interfaces
    store = with_interfaces(get_typestore(Stores.ROS2_JAZZY))
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    writer = Writer(out, version=9, storage_plugin=plugin)
    try:
        writer.open()
        reindex.resilient(writer)
    except WriterError:   # created between the check and here
        raise RecordingError(f"recording '{out}': already exists, not overwritten") from None
    except OSError as exc:
        raise RecordingError(f"recording '{out}': cannot be created ({exc.strerror or exc})") from None
    counts = dict.fromkeys(selected, 0)
    context = node = executor = None
    started = time.monotonic()
    reason = "stopped"
    from .common import StopFlag

    try:
        with StopFlag() as stop:
            conns = {t: writer.add_connection(t, mt, typestore=store, offered_qos_profiles=_bag_qos(t))
                     for t, mt in selected.items()}
            reindex.make_durable(writer)   # the topics are on disk before the first message
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.node import Node

            context = _init_rclpy()
            node = Node("eha_fdd_recorder", context=context, start_parameter_services=False,
                        enable_rosout=False)

            def on_first(topic: str) -> None:
                print(f"eha-fdd record: receiving (first message on {topic} after "
                      f"{time.monotonic() - started:.2f} s)", file=stream, flush=True)

            for topic, cls in classes.items():
                _RawTopic(node, topic, cls, writer, conns[topic], counts, on_first)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            print(f"eha-fdd record: recording {len(selected)} topics into {out} ({storage})"
                  + (f" for {duration_s:g} s" if duration_s else "") + "; SIGINT/SIGTERM stops",
                  file=stream, flush=True)
            started = time.monotonic()
            deadline = started + duration_s if duration_s else math.inf
            next_flush = started + flush_interval_s
            while not stop:
                now = time.monotonic()
                if now >= deadline:
                    reason = f"duration {duration_s:g} s reached"
                    break
                if now >= next_flush:
                    reindex.make_durable(writer)
                    # what arrives from `now` on is durable once the next flush ends: it starts
                    # early by what this one took past its due time (a batch of writes, the flush)
                    next_flush = now + flush_interval_s - (time.monotonic() - next_flush)
                executor.spin_once(timeout_sec=max(0.0, min(_POLL_S, deadline - now, next_flush - now)))
            if stop:
                reason = f"stopped by {signal.Signals(stop.signal).name}"
            # what has already arrived goes into the bag too: spin without waiting until quiet
            quiet, t_drain = 0, time.monotonic()
            while quiet < 3 and time.monotonic() - t_drain < _FINAL_DRAIN_S:
                before = sum(counts.values())
                executor.spin_once(timeout_sec=0.0)
                quiet = quiet + 1 if sum(counts.values()) == before else 0
            # the signal handlers stay installed until the bag is closed: a second signal
            # cannot interrupt the close
            elapsed = time.monotonic() - started
            if context is not None:
                _shutdown(context, node, executor)
                context = None
            reindex.close(writer)
    except OSError as exc:   # the disk, not the code: one line
        raise RecordingError(f"recording '{out}': write failed ({exc.strerror or exc})") from None
    finally:
        if context is not None:
            _shutdown(context, node, executor)
        if writer.storage is not None:   # an exception above: still try to write metadata.yaml
            try:
                writer.close()
            except Exception:
                pass
    total = sum(counts.values())
    per_topic = ", ".join(f"{t} {n}" for t, n in counts.items())
    print(f"eha-fdd record: wrote {out} ({storage}, {reason} after {elapsed:.2f} s): {total} messages: "
          f"{per_topic}", file=stream, flush=True)
    return 0


def play(bag_dir: str | Path, rate: float = 1.0, stream=None) -> int:
    """Publish a recording onto its topics at the recorded pace x ``rate``; see the module."""
    from rosbags.rosbag2 import Reader

    stream = stream or sys.stderr
    if not (math.isfinite(rate) and rate >= 0):
        raise LiveError(f"--rate {rate:g}: must be >= 0 (0 = as fast as possible)")
    path = check_bag_dir(bag_dir)
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises many types for damaged metadata/storage files
        raise unreadable(path, exc) from None
    context = node = None
    published = 0
    lag_max = 0.0
    interrupted = None
    try:
        for conn in reader.connections:
            expected = TOPICS.get(conn.topic)
            if expected is not None and conn.msgtype != expected:
                raise RecordingError(f"recording '{path}': topic '{conn.topic}' has type {conn.msgtype}, "
                                     f"expected {expected}")
        classes, skipped = {}, set()
        for c in reader.connections:
            try:
                classes[(c.topic, c.msgtype)] = message_class(c.msgtype)
            except LiveError:
                if c.topic in TOPICS:
                    raise
                skipped.add(c.topic)   # not the contract's, and its type is not installed here
        playable = [c for c in reader.connections if (c.topic, c.msgtype) in classes]
        if not playable:
            raise RecordingError(f"recording '{path}': no topics to publish")
        from rclpy.duration import Duration
        from rclpy.node import Node

        from .common import StopFlag

        with StopFlag() as stop:
            context = _init_rclpy()
            node = Node("eha_fdd_player", context=context, start_parameter_services=False, enable_rosout=False)
            pubs = {key: node.create_publisher(cls, key[0], _qos(key[0])) for key, cls in classes.items()}
            by_conn = {c.id: pubs[(c.topic, c.msgtype)] for c in playable}
            # discovery: wait (bounded) until every topic has a subscriber, or nothing we publish
            # before the match reaches it
            # (a subscriber process's endpoints arrive together, so once one topic has matched,
            # the others get DISCOVERY_SETTLE_S more, for consumers of only some topics)
            t_wait = time.monotonic()
            first_match = None
            while not stop and (now := time.monotonic()) - t_wait < DISCOVERY_WAIT_S:
                have = [p.get_subscription_count() > 0 for p in pubs.values()]
                if all(have):
                    break
                if any(have):
                    first_match = first_match or now
                    if now - first_match >= DISCOVERY_SETTLE_S:
                        break
                time.sleep(0.01)
            waited = time.monotonic() - t_wait
            matched = sum(p.get_subscription_count() > 0 for p in pubs.values())
            messages = reader.messages(connections=playable)
            read = {c.id: 0 for c in playable}
            first_log = None
            t0 = time.perf_counter()
            while not stop:
                try:
                    conn, log_ns, raw = next(messages)
                except StopIteration:
                    break
                except Exception as exc:
                    raise unreadable(path, exc) from None
                if first_log is None:
                    first_log, t0 = log_ns, time.perf_counter()
                if rate > 0:
                    due = t0 + (log_ns - first_log) / 1e9 / rate
                    while not stop and (delay := due - time.perf_counter()) > 0:
                        time.sleep(min(delay, _POLL_S))
                    lag_max = max(lag_max, time.perf_counter() - due)
                if stop:
                    break
                by_conn[conn.id].publish(bytes(raw))
                published += 1
                read[conn.id] += 1
            elapsed = time.perf_counter() - t0
            t_ack = time.monotonic()
            acked = all(p.wait_for_all_acked(Duration(seconds=max(0.0, t_ack + ACK_WAIT_S - time.monotonic())))
                        for p in pubs.values())
            t_ack = time.monotonic() - t_ack
            interrupted = stop.signal
            for c in playable if not interrupted else ():   # as read_recording: a damaged chunk
                if read[c.id] != c.msgcount:                 # can end the iteration without an error
                    raise RecordingError(f"recording '{path}': topic '{c.topic}' has {read[c.id]} readable "
                                         f"messages of {c.msgcount} listed in metadata.yaml (corrupt storage)")
            span = (reader.duration if reader.message_count else 0) / 1e9
            total = sum(c.msgcount for c in playable)
            _shutdown(context, node)
            context = None
    finally:
        if context is not None:
            _shutdown(context, node)
        reader.close()
    pace = f"rate {rate:g}" if rate > 0 else "as fast as possible"
    status = f"interrupted by {signal.Signals(interrupted).name}; " if interrupted else ""
    print(f"eha-fdd replay: {status}published {published}/{total} messages on {len(pubs)} topics "
          f"from {path} in {elapsed:.2f} s ({pace}; recorded {span:.2f} s"
          + (f", max lag {lag_max * 1e3:.1f} ms" if rate > 0 else "")
          + f"); subscribers on {matched}/{len(pubs)} topics after {waited:.2f} s"
          + ("" if acked else f"; not all acknowledged after {t_ack:.1f} s")
          + (f"; skipped {', '.join(sorted(skipped))} (type not installed)" if skipped else ""),
          file=stream, flush=True)
    return 130 if interrupted else 0


def cmd_play(args) -> int:
    """``eha-fdd replay BAG --publish [--rate R]`` (called from cli.cmd_replay)."""
    if not args.publish:
        raise LiveError("--rate: only with --publish")
    if args.json:
        raise LiveError("--json: not with --publish (nothing is detected when publishing)")
    return play(args.bag, rate=1.0 if args.rate is None else args.rate)
