"""Shared MCAP helpers: named JSON schemas, provenance metadata, and a reader that decodes every
message (JSON and the foxglove protobuf schemas) with the `mcap` package.

Every MCAP vidrecon writes carries a metadata record named "vidrecon" with key "provenance"
(JSON: tool version and the sha256 of the inputs), and its JSON channels use named schemas
("vidrecon.<Name>") so Foxglove shows what a topic holds instead of "schema-xxxx".
"""

from __future__ import annotations

import json

PROVENANCE_METADATA = "vidrecon"


def json_schema(name: str, properties: dict, description: str = "") -> "object":
    """A foxglove.Schema (jsonschema encoding) named `vidrecon.<name>`; properties: {field: json-schema}."""
    import foxglove

    doc = {"title": f"vidrecon.{name}", "type": "object", "properties": properties}
    if description:
        doc["description"] = description
    return foxglove.Schema(
        name=f"vidrecon.{name}", encoding="jsonschema", data=json.dumps(doc, sort_keys=True).encode()
    )


def json_channel(topic: str, name: str, properties: dict, context, description: str = ""):
    """A JSON channel on `topic` with the named schema (log dicts with channel.log(dict, log_time=ns))."""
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
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[_ProtobufDecoderFactory(), _JsonDecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            yield channel.topic, (schema.name if schema else None), message.log_time, decoded


def read_metadata(path) -> dict:
    """{metadata record name: {key: value}} of an MCAP file."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}


def channel_schemas(path) -> dict:
    """{topic: (message_encoding, schema name)} of an MCAP file."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    return {
        c.topic: (c.message_encoding, s.schemas[c.schema_id].name if c.schema_id else None) for c in s.channels.values()
    }
