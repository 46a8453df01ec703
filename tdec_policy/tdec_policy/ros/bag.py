"""rosbag2 bag directories (metadata version 9, MCAP storage) written without rosbag2.

rosbag2 is not installable on the PyPI-wheel ROS 2 this project runs on, so the recorder writes the
same on-disk layout itself: ``<bag>/metadata.yaml`` plus ``<bag>/<bag>_0.mcap`` with the ``ros2``
MCAP profile. The layout follows rosbag2 Jazzy (rosbag2_storage/yaml.hpp, qos.cpp,
rosbag2_storage_mcap, LocalMessageDefinitionSource), so ``ros2 bag``, rosbags and Foxglove read it.
"""

from __future__ import annotations

import importlib
import os
import re
from pathlib import Path
from typing import Any

import yaml
from ament_index_python.packages import get_package_share_directory
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from rclpy.duration import Duration
from rclpy.qos import (
    QoSDurabilityPolicy,
    QoSHistoryPolicy,
    QoSLivelinessPolicy,
    QoSProfile,
    QoSReliabilityPolicy,
)

# rosbag2's "no message yet" starting time: std::chrono::nanoseconds::max().
_NO_TIME = 2**63 - 1
_NS_PER_S = 1_000_000_000
_LIBRARY = f"tdec_policy record; {LIBRARY_IDENTIFIER}"

# Field types in a .msg text ("pkg/Name" in "pkg/Name[<=3] name"), as rosbag2 finds dependencies.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
# rosbag2's list plus wstring, which it would otherwise mistake for a type of the same package.
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
                         "int32", "uint32", "int64", "uint64", "string", "wstring"})
_DELIMITER = "=" * 80 + "\n"


def _split_type(type_name: str) -> tuple[str, str]:
    """("pkg", "Name") of "pkg/msg/Name" or "pkg/Name"; ValueError for anything else."""
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f"not a message type name: {type_name!r}")


def message_class(type_name: str) -> type:
    """The generated Python class of "pkg/msg/Name" (what rosidl_runtime_py.get_message would return)."""
    package, name = _split_type(type_name)
    return getattr(importlib.import_module(f"{package}.msg"), name)


def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text rosbag2 stores: the type's .msg, then each dependency, depth first.

    Raises LookupError when a package or .msg file of the type or of a dependency is not installed.
    """
    seen: set[str] = set()

    def text_with_dependencies(name: str) -> str:
        package, short = _split_type(name)
        path = Path(get_package_share_directory(package)) / "msg" / f"{short}.msg"
        try:
            text = path.read_text()
        except FileNotFoundError as err:
            raise LookupError(f"no .msg definition of {name} at {path}") from err
        dependencies = sorted({field if "/" in field else f"{package}/{field}"
                               for field in _FIELD_TYPE.findall(text) if field not in _PRIMITIVES})
        parts = [text]
        for dependency in dependencies:
            if dependency not in seen:
                seen.add(dependency)
                parts.append(f"\n{_DELIMITER}MSG: {dependency}\n{text_with_dependencies(dependency)}")
        return "".join(parts)

    return text_with_dependencies(type_name)


def _rmw_time(duration: Duration) -> dict[str, int]:
    sec, nsec = divmod(duration.nanoseconds, _NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def qos_dict(profile: QoSProfile) -> dict[str, Any]:
    """One offered QoS profile the way rosbag2 9 serialises it (policy names, rmw_time_t durations)."""
    return {
        "history": QoSHistoryPolicy(profile.history).name.lower(),
        "depth": profile.depth,
        "reliability": QoSReliabilityPolicy(profile.reliability).name.lower(),
        "durability": QoSDurabilityPolicy(profile.durability).name.lower(),
        "deadline": _rmw_time(profile.deadline),
        "lifespan": _rmw_time(profile.lifespan),
        "liveliness": QoSLivelinessPolicy(profile.liveliness).name.lower(),
        "liveliness_lease_duration": _rmw_time(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": profile.avoid_ros_namespace_conventions,
    }


class _Dumper(yaml.SafeDumper):
    """Writes plain YAML like yaml-cpp (and so rosbag2): sequences indented under their key, no aliases."""

    def ignore_aliases(self, data: object) -> bool:
        return True

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


def _dump(data: object) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False, allow_unicode=True)


class BagWriter:
    """A bag directory written as messages arrive, still readable if the process is killed.

    Messages go into MCAP chunks of ``chunk_size`` bytes; ``refresh`` also writes out the open chunk
    and rewrites metadata.yaml atomically. A killed writer thus leaves an MCAP file without summary
    whose complete chunks a streaming reader (mcap's StreamReader, ``mcap recover``) reads, and a
    metadata.yaml counting no more than those. ``close`` writes the summary that indexed readers
    (rosbags, ``ros2 bag``) need.
    """

    def __init__(self, path: Path, chunk_size: int = 256 * 1024) -> None:
        path.mkdir(parents=True)  # like rosbag2: never append to or overwrite an existing bag
        self.path = path
        self._file_name = f"{path.name}_0.mcap"
        self._file = open(path / self._file_name, "wb")  # noqa: SIM115 - closed in close()
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.NONE)
        self._mcap.start(profile="ros2", library=_LIBRARY)
        self._schemas: dict[str, int] = {}
        self._topics: list[dict[str, Any]] = []  # topic_metadata, index = channel id - 1
        self._counts = [0]  # messages per channel id (MCAP channel ids start at 1)
        self._start = _NO_TIME
        self._end = 0
        self._ros_distro = os.environ.get("ROS_DISTRO", "jazzy")
        self.refresh()  # a valid (empty) bag from the start

    def add_topic(self, name: str, type_name: str, offered_qos: list[QoSProfile], type_hash: str,
                  definition: str) -> int:
        """Register a topic and return the channel id to ``write`` its messages with.

        ``definition`` is the ``message_definition`` text, or "" when unknown (no schema then).
        """
        schema_id = self._schemas.get(type_name, 0)
        if not schema_id and definition:
            schema_id = self._mcap.register_schema(type_name, "ros2msg", definition.encode())
            self._schemas[type_name] = schema_id
        profiles = [qos_dict(profile) for profile in offered_qos]
        channel_id = self._mcap.register_channel(
            name, "cdr", schema_id,
            {"offered_qos_profiles": _dump(profiles).rstrip("\n"), "topic_type_hash": type_hash})
        self._topics.append({"name": name, "type": type_name, "serialization_format": "cdr",
                             "offered_qos_profiles": profiles, "type_description_hash": type_hash})
        self._counts.append(0)
        return channel_id

    def write(self, channel_id: int, data: bytes, log_time: int, publish_time: int) -> None:
        """Append one serialised (CDR) message; times in ns since the epoch."""
        self._mcap.add_message(channel_id, log_time, data, publish_time)
        self._counts[channel_id] += 1
        if log_time < self._start:
            self._start = log_time
        if log_time > self._end:
            self._end = log_time

    def counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        return {topic["name"]: count for topic, count in zip(self._topics, self._counts[1:], strict=True)}

    def refresh(self) -> None:
        """Put everything written so far on disk (as a complete chunk) and describe it in metadata.yaml."""
        self._mcap.flush()
        self._write_metadata_yaml()

    def close(self) -> None:
        """Finish the MCAP file (summary, rosbag2's metadata record) and write the final metadata.yaml."""
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": _dump(self._metadata())})
        self._mcap.finish()
        self._file.close()
        self._write_metadata_yaml()

    def _metadata(self) -> dict[str, Any]:
        total = sum(self._counts)
        starting_time = {"nanoseconds_since_epoch": self._start if total else _NO_TIME}
        duration = {"nanoseconds": self._end - self._start if total else 0}
        return {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": duration,
            "starting_time": starting_time,
            "message_count": total,
            "topics_with_message_count": [
                {"topic_metadata": topic, "message_count": count}
                for topic, count in zip(self._topics, self._counts[1:], strict=True)],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self._file_name],
            "files": [{"path": self._file_name, "starting_time": starting_time, "duration": duration,
                       "message_count": total}],
            "custom_data": None,
            "ros_distro": self._ros_distro,
        }

    def _write_metadata_yaml(self) -> None:
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(_dump({"rosbag2_bagfile_information": self._metadata()}))
        os.replace(tmp, self.path / "metadata.yaml")
