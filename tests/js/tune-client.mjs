// Live tuning through Foxglove's own protocol client (@foxglove/ws-protocol): reads the run's
// parameters, asks for a change the run must refuse, then for changes it must make once the
// run has passed a tick, and follows /<mode>/tuning (decoded with the schema the server
// advertised) until the change is in effect.
//
// node tune-client.mjs URL --mode M --after-tick K --set name=value[,name=value]
//   [--refused name=value] [--timeout S]
// Prints JSON lines: {"initial": [parameters]}, {"refusedResponse": [...]}, {"status": ...},
// {"asked": {tick}}, {"response": [...]}, {"update": [...]}, and {"tuning": message} for each
// /<mode>/tuning message until one shows every change; exits 0 once that message and an update
// showing every change have both come (the server sends them on two queues, which deliver them
// in either order).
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
const pairs = (text) =>
  text
    .split(",")
    .filter((p) => p.length > 0)
    .map((p) => {
      const [name, value] = p.split("=");
      return { name, value: Number(value), type: "float64" };
    });
const mode = opt("--mode", "tunable");
const afterTick = Number(opt("--after-tick", "0"));
const wanted = pairs(opt("--set", ""));
const refused = pairs(opt("--refused", ""));
const timeoutS = Number(opt("--timeout", "30"));

const client = new FoxgloveClient({
  ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"]),
});
setTimeout(() => {
  console.error(`timed out after ${timeoutS} s`);
  finish(4);
}, timeoutS * 1000);

function finish(code) {
  process.stdout.write("", () => process.exit(code));
}
const print = (o) => console.log(JSON.stringify(o));

let channel;
let decoder;
let phase = "initial";
// What the run has shown of the change: on its tuning channel, and to its parameter clients.
const shown = { tuning: false, update: false };
const showsAll = (values) => wanted.every((p) => values(p.name) === p.value);
const done = () => {
  if (shown.tuning && shown.update) {
    client.close();
    finish(0);
  }
};

client.on("error", (e) => {
  console.error(`client error: ${e}`);
  finish(2);
});
client.on("close", () => finish(3));
client.on("serverInfo", (info) => {
  if (!info.capabilities.includes("parameters")) {
    console.error(`the server offers no parameters: ${info.capabilities}`);
    finish(5);
    return;
  }
  client.subscribeParameterUpdates(wanted.map((p) => p.name));
  client.getParameters([], "initial");
});
client.on("status", (s) => print({ status: s }));
client.on("parameterValues", ({ parameters, id }) => {
  if (id === "initial") {
    print({ initial: parameters });
    if (refused.length > 0) {
      client.setParameters(refused, "refused");
    } else {
      phase = "waiting";
    }
  } else if (id === "refused") {
    print({ refusedResponse: parameters });
    phase = "waiting";
  } else if (id === "set") {
    print({ response: parameters });
  } else if (id === undefined) {
    print({ update: parameters });
    const value = (name) => parameters.find((p) => p.name === name)?.value;
    if (phase === "asked" && showsAll(value)) {
      shown.update = true;
      done();
    }
  }
});
client.on("advertise", (channels) => {
  const c = channels.find((c) => c.topic === `/${mode}/tuning`);
  if (c && !channel) {
    channel = c;
    decoder = decoderFor(c);
    client.subscribe(c.id);
  }
});
client.on("message", ({ data }) => {
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const m = decoder.toObject(decoder.decode(bytes), { longs: Number, defaults: true });
  if (phase === "waiting" && m.tick >= afterTick) {
    phase = "asked";
    print({ asked: { tick: m.tick } });
    client.setParameters(wanted, "set");
    return;
  }
  if (phase === "asked" && !shown.tuning) {
    print({ tuning: m });
    if (showsAll((name) => m[name])) {
      shown.tuning = true;
      done();
    }
  }
});
