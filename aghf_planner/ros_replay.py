"""``aghf-replay --publish``: recorded messages into a live ROS 2 graph, at the recorded pace.

The ROS half of :mod:`aghf_planner.replay`, which imports this module only for ``--publish`` so
that reading, summarising and plotting a recording need no ROS install.
"""

from __future__ import annotations

import importlib
import sys
import time
from collections.abc import Sequence
from typing import Any

import rclpy
import yaml
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message

from .replay import Recording, ReplayError
from .result import NS


def qos_from_yaml(text: str) -> Any:
    """An rclpy QoSProfile from ``offered_qos_profiles`` (rosbag2's formats 8 and 9)."""
    profile = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
    try:
        items = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        items = None
    if not isinstance(items, list) or not items or not isinstance(items[0], dict):
        return profile
    item = items[0]

    def policy(enum: Any, key: str) -> Any:
        value = item.get(key)
        try:
            if isinstance(value, int):
                return enum(value)
            if isinstance(value, str):
                return enum[value.upper()]
        except (KeyError, ValueError):
            pass
        return None

    history = policy(HistoryPolicy, 'history')
    if history is not None and history != HistoryPolicy.SYSTEM_DEFAULT:
        profile.history = history
    depth = item.get('depth')
    if isinstance(depth, int) and depth > 0:
        profile.depth = depth
    for key, enum in (('reliability', ReliabilityPolicy), ('durability', DurabilityPolicy),
                      ('liveliness', LivelinessPolicy)):
        value = policy(enum, key)
        if value is not None and value.name not in ('SYSTEM_DEFAULT', 'UNKNOWN',
                                                    'BEST_AVAILABLE'):
            setattr(profile, key, value)
    for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        d = item.get(key)
        if isinstance(d, dict) and isinstance(d.get('sec'), int):
            sec, nsec = d['sec'], int(d.get('nsec', 0))
            if 0 < sec < 2**31 - 1 or (sec == 0 and nsec > 0):  # finite and not "default"
                setattr(profile, key, Duration(seconds=sec, nanoseconds=nsec))
    return profile


def _message_class(type_name: str) -> type:
    """The Python message class of ``pkg/msg/Type``."""
    try:
        from rosidl_runtime_py.utilities import get_message
    except ImportError:
        get_message = None
    if get_message is not None:
        try:
            return get_message(type_name)
        except (AttributeError, ModuleNotFoundError, ValueError):
            pass
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        return getattr(module, parts[2])
    except (ImportError, AttributeError, IndexError):
        raise ReplayError(f'{type_name}: the message type is not installed '
                          '(source scripts/env.sh, or install its package)') from None


def publish(rec: Recording, topics: Sequence[str], *, rate: float = 1.0, wait: float = 0.0,
            out=sys.stdout) -> int:
    """Publish ``topics`` of ``rec`` with rclpy at the recorded pace times ``rate``.

    Each topic is published with the QoS it was recorded with (transient_local topics stay
    available to late subscribers until the replay ends). With ``wait`` > 0 the replay first
    waits up to that many seconds for a subscriber on each topic. Returns the exit code.
    """
    chosen = [m for m in rec.messages if m.channel.topic in topics]
    classes = {t: _message_class(rec.channels[t].type) for t in topics}
    rclpy.init()
    node = None
    try:
        node = rclpy.create_node('aghf_replay')
        pubs = {t: node.create_publisher(classes[t], t, qos_from_yaml(rec.channels[t].qos_yaml))
                for t in topics}
        deadline = time.monotonic() + wait
        while wait > 0 and time.monotonic() < deadline and rclpy.ok():
            if all(p.get_subscription_count() > 0 for p in pubs.values()):
                break
            time.sleep(0.02)
        print(f'publishing {len(chosen)} messages on {len(topics)} topics at rate {rate:g}',
              file=out, flush=True)
        start_wall = time.monotonic()
        first = chosen[0].log_time if chosen else 0
        for m in chosen:
            due = start_wall + (m.log_time - first) / NS / rate
            while rclpy.ok():
                left = due - time.monotonic()
                if left <= 0:
                    break
                time.sleep(min(left, 0.05))
            if not rclpy.ok():
                return 130
            pubs[m.channel.topic].publish(deserialize_message(m.data, classes[m.channel.topic]))
        for p in pubs.values():  # reliable messages reach the matched subscribers first
            p.wait_for_all_acked(Duration(seconds=2.0))
        print('done', file=out, flush=True)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
