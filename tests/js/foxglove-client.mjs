// A Foxglove WebSocket client made of parts we did not write: Foxglove's own protocol client
// (@foxglove/ws-protocol), Foxglove's published message schemas (@foxglove/schemas, turned into
// .proto text by its own generator) and protobufjs. Messages of a `foxglove.*` schema are
// decoded with the published schema, not with the one the server sent; other channels with the
// schema the server advertised (a protobuf FileDescriptorSet).
//
// node foxglove-client.mjs URL --topics T1,T2 [--count N] [--advertised-only]
// Prints JSON lines: {"advertised": [{topic, schemaName, encoding}]}, then one
// {"topic", "logTime", "message"} per message, until every topic has N messages (or the server
// closes the connection).
import { args, connect, finish, opt, url } from "./client.mjs";
import { decoderFor } from "./published.mjs";

const topics = opt("--topics", "").split(",").filter((t) => t.length > 0);
const count = Number(opt("--count", "5"));
const advertisedOnly = args.includes("--advertised-only");

const client = connect(url);
const decoders = new Map();
const seen = new Map(topics.map((t) => [t, 0]));
const subscriptions = new Map();
let advertised = [];
let subscribed = false;

function done() {
  return topics.every((t) => seen.get(t) >= count);
}

client.on("error", (e) => {
  console.error(`client error: ${e}`);
  finish(2);
});
client.on("close", () => finish(done() ? 0 : 3));
client.on("advertise", (channels) => {
  advertised = advertised.concat(channels);
  if (subscribed || !topics.every((t) => advertised.some((c) => c.topic === t))) {
    return;
  }
  subscribed = true;
  console.log(
    JSON.stringify({
      advertised: advertised.map((c) => ({
        topic: c.topic,
        schemaName: c.schemaName,
        encoding: c.encoding,
      })),
    }),
  );
  if (advertisedOnly) {
    client.close();
    finish(0);
    return;
  }
  for (const t of topics) {
    const channel = advertised.find((c) => c.topic === t);
    decoders.set(channel.id, decoderFor(channel));
    subscriptions.set(client.subscribe(channel.id), channel);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const channel = subscriptions.get(subscriptionId);
  if (!channel || seen.get(channel.topic) >= count) {
    return;
  }
  const type = decoders.get(channel.id);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const message = type.toObject(type.decode(bytes), { longs: Number, defaults: true });
  seen.set(channel.topic, seen.get(channel.topic) + 1);
  console.log(JSON.stringify({ topic: channel.topic, logTime: Number(timestamp), message }));
  if (done()) {
    client.close();
    finish(0);
  }
});
