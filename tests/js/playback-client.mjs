// A client of the Foxglove WebSocket protocol's playback control, written for the tests from
// the protocol's message layouts: @foxglove/ws-protocol 0.8.0 (the newest on npm) has no
// playback control request. It speaks to the server over a plain WebSocket (`ws`) and decodes
// scenes with Foxglove's published schemas (./published.mjs).
//
// node playback-client.mjs URL --topic T --seek SECONDS --speed S --count N
// Subscribes to T, pauses at SECONDS (a seek), waits for the server's playback state and the
// scene shown there, then plays at speed S and takes N more messages. Prints JSON lines:
// {"serverInfo"}, {"playbackState"} (for each state the server sends), {"topic", "logTime",
// "message", "after"} ("after": "seek" or "play").
import WebSocket from "ws";
import { finish, opt, url } from "./client.mjs";
import { decoderFor } from "./published.mjs";

const topic = opt("--topic", "/tunable/scene");
const seekNs = BigInt(Math.round(Number(opt("--seek", "5")) * 1e9));
const speed = Number(opt("--speed", "4"));
const count = Number(opt("--count", "3"));

const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
ws.binaryType = "nodebuffer";
let channel;
let decoder;
let phase = "seek";
let playing = 0;

/// Client binary opcode 3: command u8 (0 play, 1 pause), speed f32, had_seek u8, seek_time u64,
/// request id (u32 length, UTF-8), all little endian.
function playbackRequest(command, seek, id) {
  const idBytes = Buffer.from(id, "utf8");
  const b = Buffer.alloc(1 + 1 + 4 + 1 + 8 + 4 + idBytes.length);
  let o = b.writeUInt8(3, 0);
  o = b.writeUInt8(command, o);
  o = b.writeFloatLE(speed, o);
  o = b.writeUInt8(seek === undefined ? 0 : 1, o);
  o = b.writeBigUInt64LE(seek === undefined ? 0n : seek, o);
  o = b.writeUInt32LE(idBytes.length, o);
  idBytes.copy(b, o);
  return b;
}

ws.on("error", (e) => {
  console.error(`client error: ${e}`);
  finish(2);
});
ws.on("close", () => finish(phase === "done" ? 0 : 3));
ws.on("message", (data, isBinary) => {
  if (!isBinary) {
    const m = JSON.parse(data.toString());
    if (m.op === "serverInfo") {
      console.log(JSON.stringify({ serverInfo: m }));
    } else if (m.op === "advertise" && !channel) {
      channel = m.channels.find((c) => c.topic === topic);
      if (channel) {
        decoder = decoderFor(channel);
        ws.send(JSON.stringify({ op: "subscribe", subscriptions: [{ id: 1, channelId: channel.id }] }));
        ws.send(playbackRequest(1, seekNs, "seek"));
      }
    }
    return;
  }
  const op = data.readUInt8(0);
  if (op === 5) {
    // Server binary opcode 5: status u8, current_time u64, speed f32, did_seek u8, request id.
    const n = data.readUInt32LE(15);
    const state = {
      status: data.readUInt8(1),
      currentTime: Number(data.readBigUInt64LE(2)),
      speed: data.readFloatLE(10),
      didSeek: data.readUInt8(14) === 1,
      requestId: data.subarray(19, 19 + n).toString("utf8"),
    };
    console.log(JSON.stringify({ playbackState: state }));
    return;
  }
  if (op !== 1 || !decoder) {
    return;
  }
  // Server binary opcode 1: subscription id u32, log time u64, payload.
  const logTime = Number(data.readBigUInt64LE(5));
  const message = decoder.toObject(decoder.decode(data.subarray(13)), { longs: Number, defaults: true });
  if (phase === "seek") {
    if (BigInt(logTime) > seekNs) {
      return; // sent before the seek took effect
    }
    console.log(JSON.stringify({ topic, logTime, message, after: "seek" }));
    phase = "play";
    setTimeout(() => ws.send(playbackRequest(0, undefined, "play")), 300);
    return;
  }
  if (phase === "play") {
    console.log(JSON.stringify({ topic, logTime, message, after: "play" }));
    playing += 1;
    if (playing >= count) {
      phase = "done";
      ws.close();
    }
  }
});
