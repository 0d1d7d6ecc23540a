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
import { connect, finish, opt, parameters, print, url } from "./client.mjs";
import { decoderFor } from "./published.mjs";

const mode = opt("--mode", "tunable");
const afterTick = Number(opt("--after-tick", "0"));
const wanted = parameters(opt("--set", ""));
const refused = parameters(opt("--refused", ""));

const client = connect(url);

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
