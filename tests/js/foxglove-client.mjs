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
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";
import { decoderFor } from "./published.mjs";

const { FoxgloveClient } = wsProtocol;
const args = process.argv.slice(2);
const url = args[0];
const opt = (name, fallback) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : fallback;
};
const topics = opt("--topics", "").split(",").filter((t) => t.length > 0);
const count = Number(opt("--count", "5"));
const advertisedOnly = args.includes("--advertised-only");

// The SDK's server names the v1 protocol of the spec `foxglove.sdk.v1` (inline schemas in
// its advertisements, as in `foxglove.websocket.v1`, which this client's version names).
const client = new FoxgloveClient({
  ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"]),
});
const decoders = new Map();

// Every run of this client is bounded: what it waits for comes within --timeout seconds.
const timeoutS = Number(opt("--timeout", "30"));
setTimeout(() => {
  console.error(`timed out after ${timeoutS} s`);
  finish(4);
}, timeoutS * 1000);
const seen = new Map(topics.map((t) => [t, 0]));
const subscriptions = new Map();
let advertised = [];
let subscribed = false;

function done() {
  return topics.every((t) => seen.get(t) >= count);
}

/// Exits once standard output is flushed (a pipe's writes may still be pending).
function finish(code) {
  process.stdout.write("", () => process.exit(code));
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
