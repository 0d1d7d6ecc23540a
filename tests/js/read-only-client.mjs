// A client that asks a view for a change whether or not it offers parameters, through
// Foxglove's own protocol client (@foxglove/ws-protocol): what the server says of itself and
// what it answers.
//
// node read-only-client.mjs URL --set name=value[,name=value] [--timeout S]
// Prints JSON lines: {"capabilities": [...]} from the server's info, then {"status": ...} for
// the server's answer to the change; exits 0 once a status has come.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const args = process.argv.slice(2);
const url = args[0];
const opt = (name, fallback) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : fallback;
};
const wanted = opt("--set", "")
  .split(",")
  .filter((p) => p.length > 0)
  .map((p) => {
    const [name, value] = p.split("=");
    return { name, value: Number(value), type: "float64" };
  });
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

client.on("error", (e) => {
  console.error(`client error: ${e}`);
  finish(2);
});
client.on("close", () => finish(3));
client.on("serverInfo", (info) => {
  print({ capabilities: info.capabilities });
  client.setParameters(wanted, "asked");
});
client.on("status", (s) => {
  print({ status: s });
  client.close();
  finish(0);
});
