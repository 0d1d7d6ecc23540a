// Decoders for the channels of a Foxglove server: messages of a `foxglove.*` schema with
// Foxglove's published schemas (@foxglove/schemas, turned into .proto text by its own
// generator), not with the one the server sent; other channels with the schema the server
// advertised (a protobuf FileDescriptorSet, base64).
import schemas from "@foxglove/schemas/internal.js";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

/// Foxglove's published schemas, as one protobufjs root.
export function publishedRoot() {
  const root = new protobuf.Root();
  const enums = Object.values(schemas.foxgloveEnumSchemas);
  for (const s of Object.values(schemas.foxgloveMessageSchemas)) {
    const text = schemas.generateProto(s, enums.filter((e) => e.parentSchemaName === s.name));
    protobuf.parse(text, root, { keepCase: true });
  }
  for (const f of ["google/protobuf/timestamp.proto", "google/protobuf/duration.proto"]) {
    root.addJSON(protobuf.common.get(f).nested);
  }
  root.resolveAll();
  return root;
}

const published = publishedRoot();

export function decoderFor(channel) {
  if (channel.encoding !== "protobuf") {
    throw new Error(`${channel.topic}: encoding ${channel.encoding}, expected protobuf`);
  }
  if (channel.schemaName.startsWith("foxglove.")) {
    return published.lookupType(channel.schemaName);
  }
  const bytes = Buffer.from(channel.schema, "base64");
  const set = descriptor.FileDescriptorSet.decode(bytes);
  return protobuf.Root.fromDescriptor(set).lookupType(channel.schemaName);
}

