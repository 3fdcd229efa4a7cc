"""Shared MCAP helpers: named JSON schemas, provenance metadata, and a reader that decodes every
message (JSON and the foxglove protobuf schemas) with the `mcap` package.

Every MCAP vidrecon writes carries a metadata record named "vidrecon" with key "provenance"
(JSON: tool version and the sha256 of the inputs), and its JSON channels use named schemas
("vidrecon.<Name>") so Foxglove shows what a topic holds instead of "schema-xxxx".
"""

from __future__ import annotations

import json

import numpy as np
from scipy.spatial.transform import Rotation

PROVENANCE_METADATA = "vidrecon"


def json_schema(name: str, properties: dict, description: str = "") -> "object":
    """A foxglove.Schema (jsonschema encoding) named `vidrecon.<name>`; properties: {field: json-schema}."""
    # lazy import: foxglove-sdk only when an MCAP file is written
    import foxglove

    doc = {"title": f"vidrecon.{name}", "type": "object", "properties": properties}
    if description:
        doc["description"] = description
    return foxglove.Schema(
        name=f"vidrecon.{name}", encoding="jsonschema", data=json.dumps(doc, sort_keys=True).encode()
    )


def json_channel(topic: str, name: str, properties: dict, context, description: str = ""):
    """A JSON channel on `topic` with the named schema (log dicts with channel.log(dict, log_time=ns))."""
    # lazy import: foxglove-sdk only when an MCAP file is written
    import foxglove

    return foxglove.Channel(
        topic, schema=json_schema(name, properties, description), message_encoding="json", context=context
    )


NUM = {"type": "number"}
INT = {"type": "integer"}
STR = {"type": "string"}
NUMS = {"type": "array", "items": {"type": "number"}}


def write_provenance(writer, prov: dict, extra: dict | None = None) -> None:
    """The "vidrecon" metadata record: provenance JSON plus optional string fields."""
    meta = {"provenance": json.dumps(prov, sort_keys=True)}
    for k, v in (extra or {}).items():
        meta[k] = v if isinstance(v, str) else json.dumps(v, sort_keys=True)
    writer.write_metadata(PROVENANCE_METADATA, meta)


class _ProtobufDecoderFactory:
    """mcap DecoderFactory for protobuf channels, built from the FileDescriptorSet in each schema."""

    def __init__(self):
        self._classes = {}

    def decoder_for(self, message_encoding, schema):
        if message_encoding != "protobuf" or schema is None or schema.encoding != "protobuf":
            return None
        # lazy import: protobuf only when an MCAP file is read
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        if schema.id not in self._classes:
            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            self._classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
        cls = self._classes[schema.id]
        return lambda data: cls.FromString(data)


class _JsonDecoderFactory:
    def decoder_for(self, message_encoding, schema):
        if message_encoding != "json":
            return None
        return lambda data: json.loads(data)


def read_messages(path, topics=None):
    """Yield (topic, schema name, log_time ns, decoded message) for every message of an MCAP file
    (JSON -> dict, protobuf -> message object). Raises if a message cannot be decoded."""
    # lazy import: the mcap reader only when an MCAP file is read
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[_ProtobufDecoderFactory(), _JsonDecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            yield channel.topic, (schema.name if schema else None), message.log_time, decoded


def read_metadata(path) -> dict:
    """{metadata record name: {key: value}} of an MCAP file."""
    # lazy import: the mcap reader only when an MCAP file is read
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}


def channel_schemas(path) -> dict:
    """{topic: (message_encoding, schema name)} of an MCAP file."""
    # lazy import: the mcap reader only when an MCAP file is read
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    return {
        c.topic: (c.message_encoding, s.schemas[c.schema_id].name if c.schema_id else None) for c in s.channels.values()
    }


# ---------------------------------------------------------------------------------------------
# the camera channels every MCAP with video frames carries (run.mcap, compare.mcap)
# ---------------------------------------------------------------------------------------------
# Foxglove's image coordinates have their origin at the top-left corner of the top-left pixel,
# OpenCV's at its centre: Foxglove px = OpenCV px + 0.5. Annotations AND the CameraCalibration
# (K, P: principal point + 0.5) are written in Foxglove's convention, so the 3-D scene Foxglove
# projects through /tf and /camera/calibration lands on the annotations.
FOXGLOVE_PX_OFFSET = 0.5


def foxglove_px(px) -> np.ndarray:
    """OpenCV pixels (..., 2) -> Foxglove image coordinates (+0.5 px)."""
    return np.asarray(px, float) + FOXGLOVE_PX_OFFSET


def calibration_fields(cam, size) -> dict:
    """foxglove.CameraCalibration fields of `cam` (vidrecon Camera) for a width x height image:
    K and P with the principal point in Foxglove's pixel origin; D in OpenCV's order."""
    K = cam.K.copy()
    K[0, 2] += FOXGLOVE_PX_OFFSET
    K[1, 2] += FOXGLOVE_PX_OFFSET
    return dict(frame_id="camera", width=int(size[0]), height=int(size[1]),
                distortion_model="equidistant" if cam.lens == "equidistant" else
                "rational_polynomial" if len(cam.dist) == 8 else "plumb_bob",
                D=[float(x) for x in (cam.dist[:4] if cam.lens == "equidistant" else cam.dist)],
                K=K.ravel().tolist(), R=np.eye(3).ravel().tolist(),
                P=np.column_stack([K, np.zeros(3)]).ravel().tolist())


def camera_transform(cam):
    """(translation (3,), quaternion x y z w) of the camera frame in the world frame (Foxglove
    FrameTransform parent "world", child "camera"; camera frame = OpenCV optical: x right, y down, z forward)."""
    return cam.position, Rotation.from_matrix(cam.R.T).as_quat()


class CameraChannels:
    """/camera/calibration, /tf (world -> camera) and /camera/annotations/reference (each reference
    point where the calibration projects its world position, with its name, and its pick), logged
    once per frame with `log(stamp, ns)`. refs: calibration.json's reference_points."""

    YELLOW = (1.0, 0.85, 0.1, 1.0)

    def __init__(self, ctx, cam, size, refs=()):
        # lazy import: foxglove-sdk only when an MCAP file is written
        from foxglove.channels import CameraCalibrationChannel, FrameTransformChannel, ImageAnnotationsChannel

        self.cam, self.fields = cam, calibration_fields(cam, size)
        self.pos, self.quat = camera_transform(cam)
        self.refs = [r for r in refs if r.get("world") is not None]
        W = np.array([r["world"] for r in self.refs], float).reshape(-1, 3)
        self.ref_px = foxglove_px(cam.project(W)) if len(W) else np.zeros((0, 2))
        self.pick_px = foxglove_px([r["px_used"] for r in self.refs]) if self.refs else np.zeros((0, 2))
        self.ch_cal = CameraCalibrationChannel("/camera/calibration", context=ctx)
        self.ch_tf = FrameTransformChannel("/tf", context=ctx)
        self.ch_ref = ImageAnnotationsChannel("/camera/annotations/reference", context=ctx) if self.refs else None

    def log(self, stamp, ns):
        # lazy import: foxglove-sdk only when an MCAP file is written
        from foxglove.messages import (
            CameraCalibration, Color, FrameTransform, ImageAnnotations, Point2, PointsAnnotation,
            PointsAnnotationType, Quaternion, TextAnnotation, Vector3,
        )

        self.ch_cal.log(CameraCalibration(timestamp=stamp, **self.fields), log_time=ns)
        p, q = self.pos, self.quat
        self.ch_tf.log(FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id="camera",
                                      translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                      rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                          w=float(q[3]))), log_time=ns)
        if self.ch_ref is None:
            return
        yellow = Color(r=self.YELLOW[0], g=self.YELLOW[1], b=self.YELLOW[2], a=1.0)
        clear = Color(r=0, g=0, b=0, a=0)
        proj = PointsAnnotation(timestamp=stamp, type=PointsAnnotationType.Points, outline_color=yellow,
                                fill_color=yellow, thickness=5.0,
                                points=[Point2(x=float(u), y=float(v)) for u, v in self.ref_px])
        picks = PointsAnnotation(timestamp=stamp, type=PointsAnnotationType.Points, outline_color=yellow,
                                 fill_color=clear, thickness=2.0,
                                 points=[Point2(x=float(u), y=float(v)) for u, v in self.pick_px])
        texts = [TextAnnotation(timestamp=stamp, position=Point2(x=float(u) + 6, y=float(v) + 12), text=r["name"],
                                font_size=11.0, text_color=yellow, background_color=Color(r=0, g=0, b=0, a=0.5))
                 for r, (u, v) in zip(self.refs, self.ref_px)]
        self.ch_ref.log(ImageAnnotations(points=[proj, picks], texts=texts), log_time=ns)
