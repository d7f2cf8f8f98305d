"""``aghf-replay``: read a flow recording (MCAP), summarise it, plot it, or publish it.

    aghf-replay FILE.mcap                  what is in it: system, snapshots, s range, the plan
    aghf-replay FILE.mcap --plot DIR       the PNGs of ``aghf-plan --plot``, from the file alone
    aghf-replay FILE.mcap --publish        the recorded topics into a live ROS 2 graph, at the
                                           recorded pace (``--rate``), for subscribers that do
                                           not run ``ros2 bag play``

The reader streams the file record by record with ``mcap`` and decodes with
``mcap_ros2``'s decoder, so a recording cut short (a planner killed mid-plan) gives what was
written before the cut; the summary says the file was truncated. Only ``--publish`` imports
rclpy. Exit codes: 0 done, 2 bad input (a file that is missing, not MCAP, not a flow recording,
unknown topics); errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .console import ArgumentParser, UsageError, console_main, import_extra
from .result import NS, PlanResult, PlanStatus, Snapshot

TOPIC_PREFIX = '/aghf/'
OLD_SUMMARY_KEYS = {'T': 'terminal_time', 'E': 'energy'}
"""Keys of /aghf/plan/summary in files written before it was ``PlanResult.summary``."""


class ReplayError(Exception):
    """A recording that cannot be read or used (one line, exit 2)."""


@dataclass(frozen=True)
class Channel:
    """One recorded topic: its type, encoding, schema and the QoS it was offered with."""

    id: int
    topic: str
    type: str
    message_encoding: str
    qos_yaml: str
    schema: Any = None


@dataclass(frozen=True)
class RawMessage:
    """One recorded message, still CDR encoded."""

    channel: Channel
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class Recording:
    """What a recording holds; ``truncated`` when it ends before its footer."""

    path: Path
    truncated: bool = False
    complete: bool = False
    error: str = ''
    channels: dict[str, Channel] = field(default_factory=dict)
    messages: list[RawMessage] = field(default_factory=list)
    problem: dict[str, Any] | None = None
    snapshots: list[Snapshot] = field(default_factory=list)
    summary: dict[str, Any] | None = None
    controls: Any = None

    def count(self, topic: str) -> int:
        return sum(1 for m in self.messages if m.channel.topic == topic)

    @property
    def state_names(self) -> tuple[str, ...]:
        if self.controls is not None:
            return tuple(self.controls.state_names)
        if self.problem:
            return tuple(self.problem.get('problem', {}).get('states', ()))
        return ()


# --- reading -------------------------------------------------------------------------------------

def read_recording(path: str | Path) -> Recording:
    """Read every record of ``path`` in file order, tolerating a file cut short.

    Raises :class:`ReplayError` for a file that cannot be opened or is not MCAP, and
    :class:`~aghf_planner.console.MissingExtraError` without the ``mcap`` extra.
    """
    for module in ('mcap', 'mcap_ros2'):
        import_extra(module, 'mcap', 'reading a recording')
    rec = Recording(Path(path))
    try:
        stream = open(rec.path, 'rb')  # noqa: SIM115 - closed below
    except OSError as exc:
        raise ReplayError(f'{path}: cannot open the file ({exc.strerror})') from None
    with stream:
        _read_records(rec, stream)
    if not rec.complete:
        rec.truncated = True
    rec.messages.sort(key=lambda m: m.log_time)  # stable: file order within one log time
    _decode_flow(rec)
    return rec


def _read_records(rec: Recording, stream: Any) -> None:
    """The channels and messages of ``stream`` into ``rec``, up to a cut or a bad tail."""
    from mcap.exceptions import InvalidMagic
    from mcap.records import Channel as McapChannel
    from mcap.records import DataEnd, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Any] = {}
    by_id: dict[int, Channel] = {}
    records = 0
    try:
        for record in StreamReader(stream, validate_crcs=True).records:
            records += 1
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, McapChannel) and record.id not in by_id:
                schema = schemas.get(record.schema_id)
                ch = Channel(record.id, record.topic, schema.name if schema is not None else '',
                             record.message_encoding,
                             record.metadata.get('offered_qos_profiles', ''), schema)
                by_id[record.id] = ch
                rec.channels.setdefault(ch.topic, ch)
            elif isinstance(record, Message) and record.channel_id in by_id:
                rec.messages.append(RawMessage(by_id[record.channel_id], record.log_time,
                                               record.publish_time, record.data))
            elif isinstance(record, (DataEnd, Footer)):
                rec.complete = True
    except InvalidMagic:
        raise ReplayError(f'{rec.path}: not an MCAP file') from None
    except Exception as exc:  # EndOfFile, a struct error, a CRC error: a cut or bad tail
        if records == 0:
            raise ReplayError(f'{rec.path}: not an MCAP file ({exc or type(exc).__name__})'
                              ) from None
        rec.truncated = True
        rec.error = str(exc) or type(exc).__name__


def _decoders(rec: Recording) -> dict[int, Any]:
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    out = {}
    for ch in rec.channels.values():
        if ch.schema is not None:
            out[ch.id] = factory.decoder_for(ch.message_encoding, ch.schema)
    return out


def _decode_flow(rec: Recording) -> None:
    """Decode the /aghf/ topics: problem, snapshots, the plan's controls and summary."""
    decoders = _decoders(rec)
    for m in rec.messages:
        topic = m.channel.topic
        if topic not in ('/aghf/problem', '/aghf/snapshot', '/aghf/plan/controls',
                         '/aghf/plan/summary'):
            continue
        decode = decoders.get(m.channel.id)
        if decode is None:
            continue
        try:
            msg = decode(m.data)
        except Exception as exc:  # a message cut or corrupted: keep the rest
            rec.error = rec.error or f'{topic}: cannot decode a message ({exc})'
            continue
        if topic == '/aghf/problem':
            rec.problem = _json(msg.data)
        elif topic == '/aghf/snapshot':
            n = max(len(msg.state_names), 1)
            times = np.asarray(msg.times, dtype=float)
            states = np.asarray(msg.states, dtype=float).reshape(len(times), n)
            rec.snapshots.append(Snapshot(
                float(msg.s), float(msg.action_value), times, states, float(msg.terminal_time),
                int(getattr(msg, 'stage', 0)), float(getattr(msg, 'penalty', math.nan)),
                float(getattr(msg, 'endpoint_error', math.nan))))
        elif topic == '/aghf/plan/controls':
            rec.controls = msg
        else:
            rec.summary = current_summary(_json(msg.data))


def _json(text: str) -> dict[str, Any] | None:
    try:
        value = json.loads(text)
    except ValueError:
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            return None
    return value if isinstance(value, dict) else None


def current_summary(value: dict[str, Any] | None) -> dict[str, Any] | None:
    """A recorded summary with the keys of :meth:`PlanResult.summary`, old files' renamed."""
    if value is None:
        return None
    return {OLD_SUMMARY_KEYS.get(key, key): item for key, item in value.items()}


def _nan(x: Any) -> float:
    return float('nan') if x is None else float(x)


def plan_result(rec: Recording) -> PlanResult:
    """A :class:`PlanResult` rebuilt from the recording (for :func:`plotting.write_plots`).

    ``action_history`` is the snapshots' (s, action); the plan's arrays are empty when the
    recording holds no plan (a failed plan, or a file cut before the end).
    """
    summary = rec.summary or {}
    history = np.array([(s.s, s.action) for s in rec.snapshots], dtype=float).reshape(-1, 2)
    try:
        status = PlanStatus(int(summary['status']))
    except (KeyError, TypeError, ValueError):
        status = PlanStatus.INTERNAL_ERROR
    message = str(summary.get('message', 'the recording holds no plan summary'))
    common: dict[str, Any] = dict(
        success=bool(summary.get('success', False)),
        status=status,
        message=message,
        terminal_time=_nan(summary.get('terminal_time')),
        energy=_nan(summary.get('energy')),
        endpoint_error=_nan(summary.get('endpoint_error')),
        solve_seconds=float(summary.get('solve_seconds') or 0.0),
        action_history=history,
        state_names=rec.state_names,
    )
    c = rec.controls
    if c is None:
        problem = (rec.problem or {}).get('problem', {})
        return PlanResult(control_names=tuple(problem.get('controls', ())), **common)
    m, n = len(c.control_names), len(c.state_names)
    t = np.array([p.time_from_start.sec + p.time_from_start.nanosec / NS for p in c.points])
    controls = np.array([list(p.controls) for p in c.points], dtype=float).reshape(-1, m)
    states = np.array([list(p.states) for p in c.points], dtype=float).reshape(-1, n)
    common.update(terminal_time=float(c.terminal_time), energy=float(c.energy))
    return PlanResult(time=t, states=states, controls=controls,
                      control_names=tuple(c.control_names), **common)


# --- the summary ---------------------------------------------------------------------------------

def describe(rec: Recording) -> str:
    """The lines ``aghf-replay FILE`` prints."""
    problem = (rec.problem or {}).get('problem', {})
    lines = [f'file: {rec.path}']
    if rec.truncated:
        why = f' ({rec.error})' if rec.error else ''
        lines.append('state: TRUNCATED: the file ends before its footer (the recording was cut '
                     f'short); what was written before the cut is shown{why}')
    else:
        lines.append('state: complete')
    if problem:
        lines.append(f"system: {problem.get('system', '?')}   problem: "
                     f"{problem.get('name') or '(unnamed)'}   states: "
                     f"{', '.join(problem.get('states', []))}   start: {problem.get('start')}"
                     f"   goal: {problem.get('goal')}")
        lines.append(f"free terminal time: {problem.get('free_terminal_time')}   solver: "
                     + ', '.join(f'{k}={v}' for k, v in problem.get('solver', {}).items()
                                 if k in ('penalty', 'grid_points', 's_max', 'form')))
    else:
        lines.append('problem: not recorded')
    snaps = rec.snapshots
    if snaps:
        lines.append(f'snapshots: {len(snaps)}   s: {snaps[0].s:.4g} .. {snaps[-1].s:.4g}   '
                     f'action: {snaps[0].action:.6g} -> {snaps[-1].action:.6g}   '
                     f'T estimate: {snaps[-1].terminal_time:.6g}')
    else:
        lines.append('snapshots: 0')
    if rec.summary:
        s = rec.summary
        lines.append(f"plan: {s.get('status_name', s.get('status'))} ({s.get('status')}): "
                     f"{s.get('message', '')}")
        lines.append(f"final: T = {_fmt(s.get('terminal_time'))}  E = {_fmt(s.get('energy'))}  "
                     f"endpoint error = {_fmt(s.get('endpoint_error'), '.3g')}  solve = "
                     f"{_fmt(s.get('solve_seconds'), '.3f')} s")
    else:
        lines.append('plan: not recorded (the file ends before the plan)')
    lines.append('topics:')
    for topic, ch in sorted(rec.channels.items()):
        lines.append(f'  {topic}  {ch.type}  {rec.count(topic)} messages')
    if rec.messages:
        span = (rec.messages[-1].log_time - rec.messages[0].log_time) / NS
        lines.append(f'duration: {span:.2f} s of log time')
    return '\n'.join(lines)


def _fmt(x: Any, spec: str = '.6g') -> str:
    return 'n/a' if x is None else format(float(x), spec)


# --- the command line ----------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    """The command line of ``aghf-replay``."""
    p = ArgumentParser(prog='aghf-replay',
                description='Summarise, plot or publish an AGHF flow recording (MCAP).')
    p.add_argument('file', help='the recording (.mcap), from aghf-plan --mcap or the node')
    p.add_argument('--plot', metavar='DIR', help='write the PNG figures of the plan into DIR')
    p.add_argument('--publish', action='store_true',
                   help='publish the recorded topics into the ROS 2 graph (needs rclpy)')
    p.add_argument('--rate', type=float, default=1.0,
                   help='playback speed factor for --publish (default 1: the recorded pace)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='publish only these topics (default: all)')
    p.add_argument('--wait', type=float, default=0.0, metavar='SECONDS',
                   help='with --publish, first wait up to SECONDS for a subscriber on each '
                        'topic')
    p.add_argument('--quiet', action='store_true', help='print no summary')
    return p


def _select_topics(rec: Recording, wanted: Iterable[str] | None) -> list[str]:
    available = sorted(rec.channels)
    if wanted is None:
        return available
    wanted = list(dict.fromkeys(wanted))
    unknown = [t for t in wanted if t not in rec.channels]
    if unknown:
        raise ReplayError(f'unknown topic(s) {", ".join(unknown)}; the recording has: '
                          f'{", ".join(available) or "none"}')
    return wanted


def _check(args: argparse.Namespace) -> argparse.Namespace:
    """The arguments argparse cannot check alone."""
    if not (args.rate > 0 and np.isfinite(args.rate)):
        raise UsageError('--rate: must be a positive number')
    if not (args.wait >= 0 and np.isfinite(args.wait)):
        raise UsageError('--wait: must be a number of seconds, 0 or more')
    if args.topics and not args.publish:
        raise UsageError('--topics: only with --publish')
    return args


def run(argv: Sequence[str] | None = None) -> int:
    """The CLI's body; returns the exit code."""
    args = _check(build_parser().parse_args(argv))
    if args.plot:  # the plot extra: a missing one is one line before the file is read
        from . import plotting  # noqa: F401
    rec = read_recording(args.file)
    if not any(t.startswith(TOPIC_PREFIX) for t in rec.channels):
        raise ReplayError(f'{args.file}: no {TOPIC_PREFIX} topics: not a flow recording of '
                          'aghf_planner')
    topics = _select_topics(rec, args.topics) if args.publish else []
    if not args.quiet:
        print(describe(rec), flush=True)
    if args.plot:
        from .plotting import write_plots

        problem = (rec.problem or {}).get('problem', {})
        files = write_plots(plan_result(rec), rec.snapshots, args.plot,
                            problem.get('obstacles') or ())
        if not args.quiet:
            print(f'plots: {", ".join(str(f) for f in files) or "none (nothing to plot)"}')
    if args.publish:
        from .ros_replay import publish  # rclpy only on this path

        return publish(rec, topics, rate=args.rate, wait=args.wait)
    return 0


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: one line and exit 2 on any bad input."""
    console_main('aghf-replay', run, argv, (ReplayError,))


if __name__ == '__main__':
    main()
