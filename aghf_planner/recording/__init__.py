"""MCAP recordings of the heat flow: the curve x(., s) as it deforms, then the plan.

A recording follows MCAP's ``ros2`` profile (``cdr`` messages, ``ros2msg`` schemas embedded, our
own types too), so Foxglove, ``ros2 bag play``, rosbags and ``aghf-replay`` read it with no ROS
install; see docs/recording.md. Three modules: :mod:`.schemas` (rosbags' Jazzy typestore and our
.msg files), :mod:`.encode` (CDR bytes) and :mod:`.writer` (:class:`FlowRecorder`). No rclpy;
it needs the ``mcap`` extra (mcap, rosbags).
"""

from .schemas import message_definition
from .writer import (
    FLUSH_PERIOD,
    LOG_STEP_NS,
    PROFILE,
    TOPICS,
    FlowRecorder,
    RecordingError,
    qos_profile_yaml,
    recording_path,
)

__all__ = [
    'FLUSH_PERIOD', 'LOG_STEP_NS', 'PROFILE', 'TOPICS', 'FlowRecorder', 'RecordingError',
    'message_definition', 'qos_profile_yaml', 'recording_path',
]
