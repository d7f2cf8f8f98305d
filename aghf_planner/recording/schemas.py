"""The message types of a recording: rosbags' ROS 2 Jazzy typestore plus our own .msg files.

The standard types (std_msgs, nav_msgs, ...) are rosbags' copies of Jazzy's, so a recording
needs no ROS install; ours are read from the installed ``aghf_interfaces`` share folder, else
from this source tree. The schema texts are rosbags' ``generate_msgdef`` (the ros2msg format).
"""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

OWN_PACKAGE = 'aghf_interfaces'
SOURCE_MSG_DIR = Path(__file__).resolve().parents[2] / OWN_PACKAGE / 'msg'


def msg_dir() -> Path:
    """Our .msg folder: installed (AMENT_PREFIX_PATH first, then this environment), else ours."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for prefix in (*prefixes, sys.prefix):
        folder = Path(prefix) / 'share' / OWN_PACKAGE / 'msg'
        if folder.is_dir():
            return folder
    if SOURCE_MSG_DIR.is_dir():
        return SOURCE_MSG_DIR
    raise FileNotFoundError(f'the {OWN_PACKAGE} message definitions are neither installed '
                            f'(share/{OWN_PACKAGE}/msg) nor in {SOURCE_MSG_DIR}')


@functools.lru_cache(maxsize=None)
def typestore(folder: Path | None = None) -> Any:
    """Jazzy's types and ours (from ``folder``, default :func:`msg_dir`); built once a process."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for path in sorted((folder or msg_dir()).glob('*.msg')):
        types.update(get_types_from_msg(path.read_text(encoding='utf-8'),
                                        f'{OWN_PACKAGE}/msg/{path.stem}'))
    store.register(types)
    return store


@functools.lru_cache(maxsize=None)
def message_definition(msgtype: str) -> str:
    """The ros2msg schema of ``msgtype`` (``pkg/msg/Type``), its dependencies included."""
    return typestore().generate_msgdef(msgtype, ros_version=2)[0]
