// A client that does not speak Foxglove's protocol: over a plain WebSocket (the `ws` package)
// it sends messages the server cannot read, then closes.
//
// node flood-client.mjs URL --count K
// Prints {"sent": K} once every message has been handed to the socket and the socket closed.
import WebSocket from "ws";

const args = process.argv.slice(2);
const url = args[0];
const i = args.indexOf("--count");
const count = Number(i >= 0 ? args[i + 1] : "1000");

const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
setTimeout(() => {
  console.error("timed out after 30 s");
  process.exit(4);
}, 30000);
ws.on("error", (e) => {
  console.error(`client error: ${e}`);
  process.exit(2);
});
ws.on("open", () => {
  for (let k = 0; k < count; k++) {
    ws.send(`not a message ${k}`);
  }
  ws.close();
});
ws.on("close", () => {
  console.log(JSON.stringify({ sent: count }));
  process.exit(0);
});
