// A client that does not speak Foxglove's protocol: over a plain WebSocket (the `ws` package)
// it sends messages the server cannot read, then closes.
//
// node flood-client.mjs URL --count K
// Prints {"sent": K} once every message has been handed to the socket and the socket closed.
import WebSocket from "ws";
import { finish, opt, print, url } from "./client.mjs";

const count = Number(opt("--count", "1000"));

const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
ws.on("error", (e) => {
  console.error(`client error: ${e}`);
  finish(2);
});
ws.on("open", () => {
  for (let k = 0; k < count; k++) {
    ws.send(`not a message ${k}`);
  }
  ws.close();
});
ws.on("close", () => {
  print({ sent: count });
  finish(0);
});
