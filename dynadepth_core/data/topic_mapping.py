"""Topic/frame mappings for bags recorded or converted by other tools (``config/mappings/*.yaml``).

A mapping renames the schema's topics and frames (:class:`~dynadepth_core.data.schema.BagTopics`,
:class:`~dynadepth_core.data.schema.FrameIds`) so every reader (inspect, BagDataset, eval, replay,
the bag player) accepts e.g. ROS 1 bags from ``kitti2bag`` or MCAP files from ``kitti2mcap``.
Shipped presets are the YAML files in ``config/mappings/`` (name = file stem); a user passes a
preset name or a path to their own YAML. :func:`detect_mapping` picks a preset from a bag's topics.

YAML keys (all optional but ``topics.image`` and ``topics.imu``)::

    description: text
    topics: {image, image_compressed, camera_info, imu, tf_static, gt_depth, gt_odom, gt_tf, velodyne}
    frames: {odom, base, imu, camera}
    imu_rate_hz: nominal IMU rate; below 50 Hz readers warn that the IMU terms are weak
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import yaml

from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS, BagTopics, FrameIds
from dynadepth_core.errors import ConfigError

LOW_IMU_RATE_HZ = 50.0
_TOPIC_KEYS = {f.name for f in dataclasses.fields(BagTopics)}
_FRAME_KEYS = {f.name for f in dataclasses.fields(FrameIds)}
_EXTRA_TOPICS = {"gt_tf", "velodyne"}


@dataclass(frozen=True)
class TopicMapping:
    """Topic and frame names of one bag layout."""

    name: str
    topics: BagTopics = DEFAULT_TOPICS
    frames: FrameIds = DEFAULT_FRAMES
    description: str = ""
    gt_tf: str | None = None
    velodyne: str | None = None
    imu_rate_hz: float | None = None

    def low_rate_warning(self) -> str | None:
        """The warning to print for a low-rate IMU layout, or None."""
        if self.imu_rate_hz is not None and self.imu_rate_hz < LOW_IMU_RATE_HZ:
            return (
                f"mapping {self.name!r}: the IMU of this layout runs at ~{self.imu_rate_hz:g} Hz; DynaDepth's IMU "
                "terms need ~100 Hz (KITTI: convert the *_extract drive with `dynadepth kitti2bag --extract`), so "
                "intervals will be rejected or the IMU losses weak"
            )
        return None


def mapping_dirs() -> list[Path]:
    """Where shipped mappings live: the source tree's ``config/mappings`` and the installed share dir."""
    here = Path(__file__).resolve().parents[2] / "config" / "mappings"
    share = Path(sys.prefix) / "share" / "dynadepth_ros" / "config" / "mappings"
    return [d for d in (here, share) if d.is_dir()]


def shipped_mappings() -> dict[str, Path]:
    """{preset name: YAML path} of the shipped mappings."""
    out: dict[str, Path] = {}
    for d in mapping_dirs():
        for p in sorted(d.glob("*.yaml")):
            out.setdefault(p.stem, p)
    return out


def parse_mapping(data: object, name: str, source: str) -> TopicMapping:
    """Validate a mapping dict (unknown keys are errors naming the key)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a topic mapping must be a YAML mapping, got {type(data).__name__}")
    unknown = set(data) - {"description", "topics", "frames", "imu_rate_hz"}
    if unknown:
        raise ConfigError(
            f"{source}: unknown key(s) {sorted(unknown)}; allowed: description, topics, frames, imu_rate_hz"
        )
    topics = dict(data.get("topics") or {})
    frames = dict(data.get("frames") or {})
    bad = set(topics) - _TOPIC_KEYS - _EXTRA_TOPICS
    if bad:
        raise ConfigError(
            f"{source}: unknown topic key(s) {sorted(bad)}; allowed: {sorted(_TOPIC_KEYS | _EXTRA_TOPICS)}"
        )
    bad = set(frames) - _FRAME_KEYS
    if bad:
        raise ConfigError(f"{source}: unknown frame key(s) {sorted(bad)}; allowed: {sorted(_FRAME_KEYS)}")
    for key in ("image", "imu"):
        if not topics.get(key):
            raise ConfigError(f"{source}: topics.{key} is required")
    rate = data.get("imu_rate_hz")
    return TopicMapping(
        name=name,
        topics=BagTopics(**{k: str(v) for k, v in topics.items() if k in _TOPIC_KEYS}),
        frames=FrameIds(**{k: str(v) for k, v in frames.items()}),
        description=str(data.get("description", "")),
        gt_tf=topics.get("gt_tf"),
        velodyne=topics.get("velodyne"),
        imu_rate_hz=float(rate) if rate is not None else None,
    )


def load_mapping(spec: str | Path) -> TopicMapping:
    """A shipped preset by name (``kitti2bag``, ``kitti2mcap``, ...) or a YAML file path."""
    presets = shipped_mappings()
    path = presets.get(str(spec)) if not str(spec).endswith((".yaml", ".yml")) else Path(spec)
    if path is None:
        if str(spec) == "dynadepth":
            return TopicMapping(name="dynadepth")
        raise ConfigError(
            f"unknown topic mapping {spec!r}: use one of {[*sorted(presets), 'dynadepth']} or a YAML path"
        )
    if not path.is_file():
        raise ConfigError(f"topic mapping file {path} not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: invalid YAML: {err}") from err
    return parse_mapping(data, path.stem, str(path))


def detect_mapping(topic_names: Iterable[str]) -> TopicMapping | None:
    """The mapping whose image and IMU topics a bag has (the project's own schema first), or None."""
    names = set(topic_names)
    default = TopicMapping(name="dynadepth")
    if {default.topics.image, default.topics.imu} <= names or {
        default.topics.image_compressed,
        default.topics.imu,
    } <= names:
        return default
    for name in shipped_mappings():
        mapping = load_mapping(name)
        if {mapping.topics.image, mapping.topics.imu} <= names:
            return mapping
    return None


def merge_topics(explicit: BagTopics, mapping: TopicMapping | None) -> BagTopics:
    """Per field: the explicit name where it differs from the schema default, else the mapping's."""
    if mapping is None:
        return explicit
    values = {}
    for f in dataclasses.fields(BagTopics):
        mine = getattr(explicit, f.name)
        values[f.name] = mine if mine != getattr(DEFAULT_TOPICS, f.name) else getattr(mapping.topics, f.name)
    return BagTopics(**values)


def resolve_topics(
    explicit: BagTopics, mapping_spec: str | None, available: Iterable[str]
) -> tuple[BagTopics, TopicMapping | None]:
    """Topics to read from a bag with ``available`` topics: ``--topics`` if given, else a detected preset.

    Explicit per-topic options (those not equal to the schema default) always win.
    """
    mapping = load_mapping(mapping_spec) if mapping_spec else detect_mapping(available)
    return merge_topics(explicit, mapping), mapping
