"""MCAP recordings of the heat flow: the curve x(., s) as it deforms, then the plan.

A recording follows MCAP's ``ros2`` profile (``cdr`` messages, ``ros2msg`` schemas embedded, our
own types too), so Foxglove, ``ros2 bag play``, rosbags and ``aghf-replay`` read it with no ROS
install; see docs/recording.md. Three modules: :mod:`.schemas` (rosbags' Jazzy typestore and our
.msg files), :mod:`.encode` (CDR bytes) and :mod:`.writer` (:class:`FlowRecorder`). No rclpy;
it needs the ``mcap`` extra (mcap, rosbags): without it, importing this package raises
:class:`~aghf_planner.console.MissingExtraError` (an ImportError; the node records nothing).
"""

from ..console import import_extra

for _module in ('mcap', 'rosbags'):
    import_extra(_module, 'mcap', 'recording')

from .schemas import message_definition  # noqa: E402
from .writer import (  # noqa: E402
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
