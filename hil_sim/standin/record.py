"""Record a HIL run to MCAP (ROS 2 profile, CDR) so Foxglove and `ros2 bag` open it.

Each topic's schema is its full ROS 2 `.msg` definition with every dependency appended,
the layout rosbag2 writes (`MSG: pkg/Name` sections after a line of '='), read from the
installed message packages rather than typed in here, so it always matches the wire type.

Messages go in as the ROS typesupport serialises them (`rclpy.serialization`): the exact
CDR bytes that went over the wire, encoded in C. (mcap_ros2's own Python encoder refuses
rclpy's numpy array fields, such as Odometry's covariance, and is slow on 600 kB images.)
mcap_ros2's reader decodes the file in the tests, which checks schema and bytes agree.

The file is written under a temporary name beside the target and renamed on `close()`:
an interrupted run leaves either the previous file or the complete new one, never half.
"""

from __future__ import annotations

import glob
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

from controller.errors import UserInputError
from controller.validation import check_output_file

SEPARATOR = "=" * 80
PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
})
_FIELD_TYPE = re.compile(r"^([A-Za-z][\w/]*(?:<=\d+)?)")


class RecordError(UserInputError):
    pass


def _share_dirs() -> list[Path]:
    """Where message packages live: the ament prefixes (a sourced ROS install), this
    Python's prefix (the pip-installed ROS wheels), and /opt/ros/* as the last resort."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, *sorted(glob.glob("/opt/ros/*"))]
    return [Path(p) / "share" for p in prefixes]


def msg_file(datatype: str) -> Path:
    package, _, name = datatype.partition("/")
    for share in _share_dirs():
        path = share / package / "msg" / f"{name}.msg"
        if path.is_file():
            return path
    raise RecordError(f"message type {datatype!r}: expected its {package}/msg/{name}.msg in a ROS share "
                      f"directory ({', '.join(str(s) for s in _share_dirs())}), found none")


def _dependencies(package: str, text: str) -> list[str]:
    """Complex field types of a .msg text, fully qualified (a bare name is in `package`)."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        m = _FIELD_TYPE.match(line)
        if not m:
            continue  # blank or comment
        base = re.sub(r"<=\d+$", "", m.group(1))  # bounded strings; constants are primitives
        if base in PRIMITIVES:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        out.append(base if "/" in base else f"{package}/{base}")
    return out


def msgdef_text(datatype: str) -> str:
    """The ROS 2 message definition of `datatype` with all its dependencies, as MCAP wants it."""
    main = msg_file(datatype).read_text()
    sections: list[str] = []
    seen = {datatype}
    stack = list(reversed(_dependencies(datatype.partition("/")[0], main)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        text = msg_file(dep).read_text()
        sections.append(f"{SEPARATOR}\nMSG: {dep}\n{text}")
        stack.extend(reversed(_dependencies(dep.partition("/")[0], text)))
    return "\n".join([main.rstrip("\n")] + [s.rstrip("\n") for s in sections]) + "\n"


def type_name(message: Any) -> str:
    """'sensor_msgs/msg/Range' -> 'sensor_msgs/Range', from an rclpy message instance."""
    module = type(message).__module__.split(".")[0]
    return f"{module}/{type(message).__name__}"


def check_writable(path: Path, option: str) -> Path:
    """Fail before the run starts if `path` cannot be written, naming the option (a run's
    outputs are replaced: the check the CLI's commands share, with overwriting allowed)."""
    return check_output_file(path, option, force=True)


class Recorder:
    """An MCAP file of ROS 2 messages, stamped with sim time (the run's own timeline)."""

    def __init__(self, path: Path) -> None:
        from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
        from mcap.writer import Writer
        from rclpy.serialization import serialize_message

        self._serialize = serialize_message
        self._schema_encoding, self._message_encoding = SchemaEncoding.ROS2, MessageEncoding.CDR
        self.path = check_writable(Path(path), "--record")
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.resolve().parent)
        self._tmp = Path(tmp)
        self._file = os.fdopen(fd, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile=Profile.ROS2, library="mmqn hil_sim")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.messages = 0

    def write(self, topic: str, message: Any, sim_ns: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            datatype = type_name(message)
            schema = self._schemas.get(datatype)
            if schema is None:
                schema = self._schemas[datatype] = self._writer.register_schema(
                    datatype, self._schema_encoding, msgdef_text(datatype).encode())
            channel = self._channels[topic] = self._writer.register_channel(topic, self._message_encoding, schema)
        self._writer.add_message(channel, log_time=sim_ns, data=self._serialize(message),
                                 publish_time=sim_ns, sequence=self.messages)
        self.messages += 1

    def close(self) -> Path:
        """Finish the file, make it durable, and move it into place."""
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.chmod(self._tmp, 0o644)
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        try:
            self._file.close()
        finally:
            self._tmp.unlink(missing_ok=True)
